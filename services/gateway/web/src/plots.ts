// Live time series on uPlot: a fixed time window, new samples appended, drawn at most once per
// animation frame (the page calls `draw` from its frame loop). Samples closer than `BUCKET_S`
// to the previous point replace it: 60 s over a few hundred pixels shows ~0.1 s per pixel, and
// fewer points keep each redraw cheap.

/// Shortest spacing of stored points, s.
const BUCKET_S = 0.04;

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

export interface SeriesSpec {
  label: string;
  stroke: string;
  dash?: number[];
  scale?: number; // multiply the value for display (e.g. m → mm)
}

export class LivePlot {
  readonly plot: uPlot;
  private cols: (number | null)[][];
  private dirty = false;
  private lastStamp = 0;
  private bucketStart = -Infinity;

  constructor(
    host: HTMLElement,
    title: string,
    unit: string,
    private series: SeriesSpec[],
    private windowS = 60,
  ) {
    this.cols = [[], ...series.map(() => [])];
    const opts: uPlot.Options = {
      title,
      width: Math.max(280, host.clientWidth || 480),
      height: 170,
      legend: { live: false },
      cursor: { show: false },
      scales: { x: { time: true } },
      axes: [
        { stroke: "#9aa4b2", grid: { stroke: "#2a3240" }, ticks: { stroke: "#2a3240" } },
        { stroke: "#9aa4b2", grid: { stroke: "#2a3240" }, ticks: { stroke: "#2a3240" }, label: unit, size: 56 },
      ],
      series: [{}, ...series.map((s) => ({ label: s.label, stroke: s.stroke, width: 2, dash: s.dash, spanGaps: false }))],
    };
    this.plot = new uPlot(opts, this.cols as uPlot.AlignedData, host);
    new ResizeObserver(() => this.plot.setSize({ width: Math.max(280, host.clientWidth), height: 170 })).observe(host);
  }

  /// One sample at `stamp_ns` (epoch ns): one value per series, null for a gap.
  add(stamp_ns: number, values: (number | null)[]) {
    const t = stamp_ns / 1e9;
    const n = this.cols[0].length;
    const replace = n > 0 && t - this.bucketStart < BUCKET_S;
    if (replace) this.cols[0][n - 1] = t;
    else {
      this.cols[0].push(t);
      this.bucketStart = t;
    }
    values.forEach((v, i) => {
      const ok = v !== null && Number.isFinite(v);
      const y = ok ? (v as number) * (this.series[i].scale ?? 1) : null;
      if (replace) this.cols[i + 1][n - 1] = y;
      else this.cols[i + 1].push(y);
    });
    const x = this.cols[0] as number[];
    let drop = 0;
    while (drop < x.length && x[drop] < t - this.windowS) drop++;
    if (drop > 0) this.cols.forEach((c) => c.splice(0, drop));
    this.lastStamp = stamp_ns;
    this.dirty = true;
  }

  /// Redraws when new samples came; returns the newest stamp drawn (0 when nothing was).
  draw(): number {
    if (!this.dirty) return 0;
    this.dirty = false;
    this.plot.setData(this.cols as uPlot.AlignedData);
    return this.lastStamp;
  }

  get length() {
    return this.cols[0].length;
  }

  /// The range (max − min) of series `i` over the window, ignoring gaps.
  range(i: number): number {
    const v = this.cols[i + 1].filter((x): x is number => x !== null);
    return v.length ? Math.max(...v) - Math.min(...v) : 0;
  }
}

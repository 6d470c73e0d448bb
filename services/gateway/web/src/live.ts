// The live WebSocket (/api/live): asks for allow-listed streams, hands telemetry (JSON text
// frames) and previews (binary frames: u32 LE header length, JSON header, JPEG) to handlers,
// reconnects by itself, and measures what reaches the page.

export interface PreviewHeader {
  topic: string;
  stamp_ns: number;
  frame_seq: number;
  width: number;
  height: number;
}

type Telemetry = (data: any) => void;
type Preview = (header: PreviewHeader, jpeg: Blob) => void;

/// Wall clock of the page, ms since the epoch, sub-millisecond (publication stamps are epoch ns).
export const nowEpochMs = () => performance.timeOrigin + performance.now();

/// What reached the page: per topic, messages received, and latency from publication (the
/// message's stamp) to the moment the page had drawn it.
export class LiveStats {
  private received = new Map<string, number[]>();
  private rendered = new Map<string, number[]>();
  private latency = new Map<string, number[]>();
  private since = nowEpochMs();

  arrived(topic: string) {
    push(this.received, topic, nowEpochMs());
  }

  /// The page's frame loop ran once.
  frame() {
    push(this.rendered, "page frames", nowEpochMs());
  }

  /// The page has drawn `topic`'s sample stamped `stamp_ns`.
  drawn(topic: string, stamp_ns: number) {
    const now = nowEpochMs();
    push(this.rendered, topic, now);
    push(this.latency, topic, now - stamp_ns / 1e6);
  }

  /// Rates over the last `windowS` seconds (or since the page opened, when that is shorter)
  /// and the latency quantiles of every sample drawn.
  summary(windowS = 10) {
    const out: Record<string, { received_hz: number; rendered_hz: number; latency_ms: Quantiles | null }> = {};
    const now = nowEpochMs();
    const span = Math.min(windowS, (now - this.since) / 1000);
    const rate = (ts: number[] | undefined) => (ts ?? []).filter((t) => now - t <= span * 1000).length / span;
    for (const topic of new Set([...this.received.keys(), ...this.rendered.keys()])) {
      out[topic] = {
        received_hz: rate(this.received.get(topic)),
        rendered_hz: rate(this.rendered.get(topic)),
        latency_ms: quantiles(this.latency.get(topic) ?? []),
      };
    }
    return out;
  }
}

export interface Quantiles {
  n: number;
  p50: number;
  p95: number;
  max: number;
}

function quantiles(xs: number[]): Quantiles | null {
  if (xs.length === 0) return null;
  const s = [...xs].sort((a, b) => a - b);
  const q = (p: number) => s[Math.min(s.length - 1, Math.floor(p * s.length))];
  return { n: s.length, p50: q(0.5), p95: q(0.95), max: s[s.length - 1] };
}

const KEEP = 20000;
function push(m: Map<string, number[]>, k: string, v: number) {
  let a = m.get(k);
  if (!a) m.set(k, (a = []));
  a.push(v);
  if (a.length > KEEP) a.splice(0, a.length - KEEP);
}

export class LiveClient {
  private ws: WebSocket | null = null;
  private handlers = new Map<string, Telemetry[]>();
  private previews: Preview[] = [];
  private stopped = false;
  private backoffMs = 250;
  readonly stats = new LiveStats();
  onConnection: (connected: boolean, why: string) => void = () => {};
  onRefused: (message: string) => void = () => {};

  on(topic: string, h: Telemetry) {
    const list = this.handlers.get(topic) ?? [];
    list.push(h);
    this.handlers.set(topic, list);
  }

  onPreview(h: Preview) {
    this.previews.push(h);
  }

  private topics(): string[] {
    return [...this.handlers.keys(), ...(this.previews.length ? ["us/preview"] : [])];
  }

  connect() {
    this.stopped = false;
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${scheme}://${location.host}/api/live`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = 250;
      ws.send(JSON.stringify({ subscribe: this.topics() }));
      this.onConnection(true, "live");
    };
    ws.onmessage = (ev) => (typeof ev.data === "string" ? this.text(ev.data) : this.binary(ev.data as ArrayBuffer));
    ws.onclose = () => {
      this.onConnection(false, "live stream lost: reconnecting");
      if (!this.stopped) {
        setTimeout(() => this.connect(), this.backoffMs);
        this.backoffMs = Math.min(this.backoffMs * 2, 5000);
      }
    };
  }

  close() {
    this.stopped = true;
    this.ws?.close();
    this.ws = null;
  }

  private text(t: string) {
    const m = JSON.parse(t);
    if (m.error) {
      this.onRefused(m.error);
      return;
    }
    if (m.failed?.length) this.onRefused(`not available: ${m.failed.join("; ")}`);
    if (!m.topic) return;
    this.stats.arrived(m.topic);
    for (const h of this.handlers.get(m.topic) ?? []) h(m.data);
  }

  private binary(b: ArrayBuffer) {
    const n = new DataView(b).getUint32(0, true);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(b, 4, n))) as PreviewHeader;
    this.stats.arrived(header.topic);
    const jpeg = new Blob([new Uint8Array(b, 4 + n)], { type: "image/jpeg" });
    for (const h of this.previews) h(header, jpeg);
  }
}

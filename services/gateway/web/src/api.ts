// REST calls to the gateway: the session cookie travels by itself; every state-changing request
// carries the session's CSRF token (from the login reply or GET /api/session).

export interface Session {
  user: string;
  role: "viewer" | "operator";
  csrf: string;
}

export class ApiError extends Error {
  constructor(
    public status: number,
    message: string,
  ) {
    super(message);
  }
}

let csrf = "";

async function call<T>(method: string, path: string, body?: unknown): Promise<T> {
  const headers: Record<string, string> = {};
  if (body !== undefined) headers["content-type"] = "application/json";
  if (method !== "GET") headers["x-csrf-token"] = csrf;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  let json: unknown = null;
  try {
    json = text ? JSON.parse(text) : null;
  } catch {
    throw new ApiError(r.status, `${method} ${path}: not JSON (${r.status})`);
  }
  if (!r.ok) {
    const msg = (json as { error?: string } | null)?.error ?? `${method} ${path}: HTTP ${r.status}`;
    throw new ApiError(r.status, msg);
  }
  return json as T;
}

export async function session(): Promise<Session | null> {
  try {
    const s = await call<Session>("GET", "/api/session");
    csrf = s.csrf;
    return s;
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) return null;
    throw e;
  }
}

export async function login(username: string, password: string): Promise<Session> {
  const s = await call<Session>("POST", "/api/login", { username, password });
  csrf = s.csrf;
  return s;
}

export const logout = () => call<unknown>("POST", "/api/logout");

export interface Started {
  exam_id: string;
  message: string;
}
export const startExam = (patient_pseudonym: string, sweep: boolean, accession_number?: string) =>
  call<Started>("POST", "/api/exams", accession_number ? { patient_pseudonym, sweep, accession_number } : { patient_pseudonym, sweep });

/** A scheduled procedure of the PACS's modality worklist. */
export interface WorklistItem {
  patient_name: string;
  patient_id: string;
  birth_date: string;
  sex: string;
  accession_number: string;
  requested_procedure_description: string;
  scheduled_start_date: string;
  scheduled_start_time: string;
  modality: string;
  scheduled_procedure_step_description: string;
}
export const worklist = () => call<{ items: WorklistItem[] }>("GET", "/api/worklist");

/** One DICOM object of an exam on its way to the PACS. */
export interface PacsObject {
  object: string;
  sop_instance_uid: string;
  state: "pending" | "stored" | "rejected";
  attempts: number;
  next_attempt_ns: number | null;
  answered_ns: number | null;
  status: number | null;
  detail: string | null;
}
export const pacsRetry = (id: string) => call<{ requeued: number }>("POST", `/api/exams/${encodeURIComponent(id)}/pacs/retry`);
export const abortExam = (id: string) => call<Started>("POST", `/api/exams/${encodeURIComponent(id)}/abort`);
export const estop = () => call<unknown>("POST", "/api/estop");
export const resetEstop = () => call<unknown>("POST", "/api/estop/reset");

export interface Report {
  exam_id: string;
  patient_pseudonym: string;
  outcome: string;
  reason: string;
  mec_diameter_mm: number;
  minor_diameter_mm: number;
  classification: string;
  recommendation: string;
  max_force_n: number;
  iterations: number;
  started_ns: number;
  finished_ns: number;
  duration_s: number;
  /** How the diameter was measured (report schema 3); null when it was not. */
  measurement: MeasurementQuality | null;
  max_diameter_mm: number;
  /** How the sweep's largest diameter was measured (schema 4): its widest station measured again. */
  max_diameter_measurement: MeasurementQuality | null;
  /** From the measured section, + towards the feet. */
  max_diameter_position_mm: number;
  /** Null unless the sweep found the bifurcation. */
  max_diameter_above_bifurcation_mm: number | null;
  sweep_caudal_end: SweepEnd | null;
  sweep_cranial_end: SweepEnd | null;
  sweep: { position_mm: number; minor_diameter_mm: number }[];
  best_frame?: boolean;
  /** Who: the worklist's patient, or the pseudonym. */
  patient?: { source: string; patient_id: string; patient_name?: string; accession_number?: string };
  /** The exam's DICOM objects and where they are. */
  pacs?: { enabled: boolean; objects: PacsObject[] };
}

/** One end of the sweep: found, or why not ("limit_reached", "detection_lost"). */
/** Frames a reported diameter comes from, those left out by reason, their spread. */
export interface MeasurementQuality {
  frames_used: number;
  frames_rejected: number;
  rejected: { not_detected: number; low_confidence: number; size_jump: number; shape_jump: number; position_jump: number };
  minor_diameter_iqr_mm: number;
  window_s: number;
  consistent: boolean;
}

export interface SweepEnd {
  status: string;
  position_mm: number;
  reason: string;
}
export const exams = () => call<{ exams: Report[] }>("GET", "/api/exams");
export const exam = (id: string) => call<Report>("GET", `/api/exams/${encodeURIComponent(id)}`);
export const health = () => call<{ services: Record<string, boolean> }>("GET", "/api/health");

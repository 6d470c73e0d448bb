//! Durable exam records (DESIGN §9): one SQLite file in WAL mode, schema versioned by
//! `PRAGMA user_version` with forward migrations. An exam row is written when the exam starts
//! and every transition is appended as it happens, so a planner killed mid-exam leaves a record;
//! the next start marks every exam still `running` as `interrupted` ([`ExamStore::recover`]).
//! Time stamps come in as arguments (ns since the Unix epoch); patients appear only by pseudonym.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;

use crate::exam::{ExamResult, Outcome, Transition};

/// Errors of the exam store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite failed; the message says what was being done.
    #[error("exam database ({what}): {source}")]
    Sqlite {
        /// What the store was doing.
        what: &'static str,
        /// The SQLite error.
        source: rusqlite::Error,
    },
    /// The file was written by a newer version of aorta.
    #[error("exam database schema version {found} is newer than this build's {supported}")]
    TooNew {
        /// Version in the file.
        found: i64,
        /// Newest version this build knows.
        supported: i64,
    },
    /// No exam with that id.
    #[error("no exam {0}")]
    NotFound(String),
    /// The file could not be created or made private.
    #[error("exam database file: {0}")]
    File(#[from] std::io::Error),
}

fn sql(what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError {
    move |source| StoreError::Sqlite { what, source }
}

/// The migrations, in order; migration `i` brings the schema to version `i + 1`.
const MIGRATIONS: [&str; 1] = ["
CREATE TABLE exams (
    id TEXT PRIMARY KEY,
    pseudonym TEXT NOT NULL,
    state TEXT NOT NULL,
    started_ns INTEGER NOT NULL,
    finished_ns INTEGER,
    outcome TEXT,
    reason TEXT,
    mec_diameter_mm REAL,
    minor_diameter_mm REAL,
    max_diameter_mm REAL,
    classification TEXT,
    recommendation TEXT,
    max_force_n REAL,
    level1_iterations INTEGER,
    level2_iterations INTEGER,
    configuration TEXT NOT NULL,
    software_version TEXT NOT NULL,
    result_json TEXT,
    best_frame_png BLOB
);
CREATE TABLE transitions (
    exam_id TEXT NOT NULL REFERENCES exams(id),
    at_ns INTEGER NOT NULL,
    phase TEXT NOT NULL,
    level INTEGER NOT NULL,
    layer INTEGER NOT NULL,
    message TEXT NOT NULL
);
CREATE INDEX transitions_by_exam ON transitions(exam_id, at_ns);
"];

/// One exam as stored.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExamRecord {
    /// Exam id.
    pub id: String,
    /// Patient pseudonym.
    pub pseudonym: String,
    /// `running`, `done`, `not-found`, `not-consistent`, `aborted` or `interrupted`.
    pub state: String,
    /// Start, ns since the epoch.
    pub started_ns: i64,
    /// End, ns since the epoch.
    pub finished_ns: Option<i64>,
    /// Why it ended without a measurement.
    pub reason: Option<String>,
    /// Minimum-enclosing-circle diameter, mm.
    pub mec_diameter_mm: Option<f64>,
    /// Obliquity-corrected diameter, mm.
    pub minor_diameter_mm: Option<f64>,
    /// Classification.
    pub classification: Option<String>,
    /// Recommendation.
    pub recommendation: Option<String>,
    /// Configuration the exam ran with (JSON).
    pub configuration: String,
    /// The aorta version that ran it.
    pub software_version: String,
    /// Transitions as `(at_ns, phase, message)`.
    pub transitions: Vec<(i64, String, String)>,
    /// Whether a best frame (PNG with overlay) is stored.
    pub has_best_frame: bool,
}

/// The exam database.
pub struct ExamStore {
    conn: Connection,
}

/// Newest schema version.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

fn outcome_state(outcome: Outcome) -> &'static str {
    match outcome {
        Outcome::Measured => "done",
        Outcome::NotFound => "not-found",
        Outcome::NotConsistent => "not-consistent",
        Outcome::Aborted => "aborted",
    }
}

fn phase_name(t: &Transition) -> String {
    serde_json::to_value(t.phase).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default()
}

impl ExamStore {
    /// Opens (or creates) the database at `path`, in WAL mode, migrated to [`SCHEMA_VERSION`].
    pub fn open(path: &Path) -> Result<ExamStore, StoreError> {
        // Pseudonyms and exam records: readable by the planner's user only.
        aorta_runtime::files::private_database(path)?;
        let conn = Connection::open(path).map_err(sql("open"))?;
        ExamStore::init(conn)
    }

    /// An in-memory database (tests, dry runs).
    pub fn in_memory() -> Result<ExamStore, StoreError> {
        ExamStore::init(Connection::open_in_memory().map_err(sql("open"))?)
    }

    fn init(conn: Connection) -> Result<ExamStore, StoreError> {
        conn.pragma_update(None, "journal_mode", "WAL").map_err(sql("enable WAL"))?;
        conn.pragma_update(None, "synchronous", "NORMAL").map_err(sql("set synchronous"))?;
        conn.pragma_update(None, "foreign_keys", "ON").map_err(sql("enable foreign keys"))?;
        conn.busy_timeout(std::time::Duration::from_secs(5)).map_err(sql("set busy timeout"))?;
        let version: i64 =
            conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(sql("read schema version"))?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { found: version, supported: SCHEMA_VERSION });
        }
        for (i, m) in MIGRATIONS.iter().enumerate().skip(version as usize) {
            let tx = conn.unchecked_transaction().map_err(sql("begin migration"))?;
            tx.execute_batch(m).map_err(sql("migrate"))?;
            tx.pragma_update(None, "user_version", i as i64 + 1).map_err(sql("write schema version"))?;
            tx.commit().map_err(sql("commit migration"))?;
        }
        Ok(ExamStore { conn })
    }

    /// The schema version of the open file.
    #[cfg(test)]
    fn schema_version(&self) -> Result<i64, StoreError> {
        self.conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(sql("read schema version"))
    }

    /// Marks every exam still `running` as `interrupted` (the planner died during it); returns
    /// their ids. Call it once at start-up, before any exam begins.
    pub fn recover(&self, now_ns: i64) -> Result<Vec<String>, StoreError> {
        let mut stmt =
            self.conn.prepare("SELECT id FROM exams WHERE state = 'running'").map_err(sql("find running"))?;
        let ids: Vec<String> = stmt
            .query_map([], |r| r.get(0))
            .map_err(sql("find running"))?
            .collect::<Result<_, _>>()
            .map_err(sql("find running"))?;
        for id in &ids {
            self.conn
                .execute(
                    "UPDATE exams SET state = 'interrupted', outcome = 'interrupted', finished_ns = ?2,
                     reason = 'the planner stopped during the exam' WHERE id = ?1",
                    params![id, now_ns],
                )
                .map_err(sql("mark interrupted"))?;
            self.conn
                .execute(
                    "INSERT INTO transitions VALUES (?1, ?2, 'interrupted', 0, 0, 'found running at planner start')",
                    params![id, now_ns],
                )
                .map_err(sql("mark interrupted"))?;
        }
        Ok(ids)
    }

    /// Records the start of an exam.
    pub fn begin(&self, id: &str, pseudonym: &str, started_ns: i64, configuration: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO exams (id, pseudonym, state, started_ns, configuration, software_version)
                 VALUES (?1, ?2, 'running', ?3, ?4, ?5)",
                params![id, pseudonym, started_ns, configuration, env!("CARGO_PKG_VERSION")],
            )
            .map_err(sql("record exam start"))?;
        Ok(())
    }

    /// Appends a transition.
    pub fn transition(&self, id: &str, at_ns: i64, t: &Transition) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO transitions VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![id, at_ns, phase_name(t), t.level, t.layer, t.message],
            )
            .map_err(sql("record transition"))?;
        Ok(())
    }

    /// Records the end of an exam with its result and, when there is one, the best frame (PNG).
    pub fn finish(
        &self,
        id: &str,
        finished_ns: i64,
        result: &ExamResult,
        best_frame_png: Option<&[u8]>,
    ) -> Result<(), StoreError> {
        let json = serde_json::to_string(result).unwrap_or_default();
        let changed = self
            .conn
            .execute(
                "UPDATE exams SET state = ?2, outcome = ?2, finished_ns = ?3, reason = ?4, mec_diameter_mm = ?5,
                 minor_diameter_mm = ?6, max_diameter_mm = ?7, classification = ?8, recommendation = ?9,
                 max_force_n = ?10, level1_iterations = ?11, level2_iterations = ?12, result_json = ?13,
                 best_frame_png = ?14 WHERE id = ?1",
                params![
                    id,
                    outcome_state(result.outcome),
                    finished_ns,
                    result.failure,
                    result.mec_diameter_mm,
                    result.minor_diameter_mm,
                    result.max_diameter_mm,
                    result.classification.map(|c| c.name()),
                    result.classification.map(|c| c.recommendation()),
                    result.max_force_n,
                    result.level1_iterations as i64,
                    result.level2_iterations as i64,
                    json,
                    best_frame_png,
                ],
            )
            .map_err(sql("record exam end"))?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_owned()));
        }
        Ok(())
    }

    /// One exam.
    pub fn get(&self, id: &str) -> Result<ExamRecord, StoreError> {
        let row = self
            .conn
            .query_row(
                "SELECT id, pseudonym, state, started_ns, finished_ns, reason, mec_diameter_mm, minor_diameter_mm,
                 classification, recommendation, configuration, software_version, best_frame_png IS NOT NULL
                 FROM exams WHERE id = ?1",
                params![id],
                |r| {
                    Ok(ExamRecord {
                        id: r.get(0)?,
                        pseudonym: r.get(1)?,
                        state: r.get(2)?,
                        started_ns: r.get(3)?,
                        finished_ns: r.get(4)?,
                        reason: r.get(5)?,
                        mec_diameter_mm: r.get(6)?,
                        minor_diameter_mm: r.get(7)?,
                        classification: r.get(8)?,
                        recommendation: r.get(9)?,
                        configuration: r.get(10)?,
                        software_version: r.get(11)?,
                        transitions: Vec::new(),
                        has_best_frame: r.get(12)?,
                    })
                },
            )
            .optional()
            .map_err(sql("read exam"))?;
        let mut rec = row.ok_or_else(|| StoreError::NotFound(id.to_owned()))?;
        let mut stmt = self
            .conn
            .prepare("SELECT at_ns, phase, message FROM transitions WHERE exam_id = ?1 ORDER BY rowid")
            .map_err(sql("read transitions"))?;
        rec.transitions = stmt
            .query_map(params![id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .map_err(sql("read transitions"))?
            .collect::<Result<_, _>>()
            .map_err(sql("read transitions"))?;
        Ok(rec)
    }

    /// Ids of all exams, newest first.
    pub fn list(&self) -> Result<Vec<String>, StoreError> {
        let mut stmt = self.conn.prepare("SELECT id FROM exams ORDER BY started_ns DESC").map_err(sql("list exams"))?;
        stmt.query_map([], |r| r.get(0))
            .map_err(sql("list exams"))?
            .collect::<Result<_, _>>()
            .map_err(sql("list exams"))
    }

    /// The stored best frame (PNG) of an exam.
    pub fn best_frame(&self, id: &str) -> Result<Option<Vec<u8>>, StoreError> {
        self.conn
            .query_row("SELECT best_frame_png FROM exams WHERE id = ?1", params![id], |r| r.get(0))
            .optional()
            .map_err(sql("read best frame"))
            .map(Option::flatten)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exam::{Exam, Phase};
    use crate::settings::ExamSettings;
    use nalgebra::Isometry3;

    fn finished_result() -> ExamResult {
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        exam.abort(1.0, "operator");
        exam.result().unwrap().clone()
    }

    #[test]
    fn exams_survive_reopening_and_running_ones_read_as_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("exams.sqlite");
        {
            let store = ExamStore::open(&path).unwrap();
            assert_eq!(store.schema_version().unwrap(), SCHEMA_VERSION);
            store.begin("E1", "P017", 1_000, "{}").unwrap();
            let t = Transition { t_s: 0.0, phase: Phase::Searching, level: 1, layer: 0, message: "started".into() };
            store.transition("E1", 1_001, &t).unwrap();
            store.begin("E2", "P018", 2_000, "{}").unwrap();
            store.finish("E2", 3_000, &finished_result(), Some(&[0x89, b'P', b'N', b'G'])).unwrap();
            // No clean close: the connection is dropped with E1 still running, as after a kill.
        }
        let store = ExamStore::open(&path).unwrap();
        assert_eq!(store.recover(5_000).unwrap(), vec!["E1".to_owned()]);
        let e1 = store.get("E1").unwrap();
        assert_eq!(e1.state, "interrupted");
        assert_eq!(e1.finished_ns, Some(5_000));
        assert_eq!(e1.transitions.len(), 2);
        assert_eq!(e1.transitions[0].1, "searching");
        let e2 = store.get("E2").unwrap();
        assert_eq!(e2.state, "aborted");
        assert!(e2.has_best_frame && e2.reason.as_deref().is_some_and(|r| r.contains("operator")));
        assert_eq!(store.best_frame("E2").unwrap().unwrap().len(), 4);
        assert_eq!(store.list().unwrap(), vec!["E2".to_owned(), "E1".to_owned()]);
        assert!(store.recover(6_000).unwrap().is_empty(), "recovery is idempotent");
        assert!(matches!(store.get("nope"), Err(StoreError::NotFound(_))));
        assert!(matches!(store.finish("nope", 1, &finished_result(), None), Err(StoreError::NotFound(_))));
        let mode: String = store.conn.query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
        assert_eq!(mode, "wal");
        #[cfg(unix)]
        for file in ["exams.sqlite", "exams.sqlite-wal", "exams.sqlite-shm"] {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.path().join(file)).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{file} holds pseudonyms: owner only");
        }
    }

    #[test]
    fn a_newer_schema_is_refused_and_duplicate_ids_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("exams.sqlite");
        let store = ExamStore::open(&path).unwrap();
        store.begin("E1", "P1", 1, "{}").unwrap();
        assert!(store.begin("E1", "P1", 2, "{}").is_err());
        store.conn.pragma_update(None, "user_version", SCHEMA_VERSION + 1).unwrap();
        drop(store);
        let e = ExamStore::open(&path).err().unwrap();
        assert!(e.to_string().contains("newer"), "{e}");
    }
}

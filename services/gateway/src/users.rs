//! The gateway's SQLite file (WAL): accounts — passwords stored as argon2id PHC strings (salt
//! from the OS), roles `viewer` and `operator` —, one audit row per command with who, when and
//! what came of it, and the exam reports seen ([`ExamHistory`]). Pure of the network; time
//! comes in as an argument.

use std::path::Path;

use argon2::Argon2;
use argon2::password_hash::rand_core::OsRng;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use rusqlite::{Connection, OptionalExtension, params};

/// Schema version this code writes (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i32 = 2;

/// Shortest accepted password, characters.
pub const MIN_PASSWORD_CHARS: usize = 10;

/// What a user may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Watch: live data, exams, reports; and the e-stop, which everyone may press.
    Viewer,
    /// Also start and abort exams and reset the e-stop.
    Operator,
}

impl Role {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
        }
    }

    /// Parses a stored or typed name.
    pub fn parse(s: &str) -> Result<Role, UserError> {
        match s {
            "viewer" => Ok(Role::Viewer),
            "operator" => Ok(Role::Operator),
            other => Err(UserError::Invalid(format!("role {other:?}: use \"viewer\" or \"operator\""))),
        }
    }
}

/// An authenticated user.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct User {
    /// Login name.
    pub name: String,
    /// Role.
    pub role: Role,
}

/// One audit row.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct AuditEntry {
    /// When, ns since the epoch.
    pub t_ns: i64,
    /// Who (a login name).
    pub user: String,
    /// What, e.g. `exam.start`, `estop.engage`, `login`.
    pub action: String,
    /// Its argument, e.g. the pseudonym or the exam id.
    pub detail: String,
    /// What came of it: `ok`, `refused: …`, `failed: …`.
    pub outcome: String,
}

/// What went wrong with the account store; the message names it.
#[derive(Debug, thiserror::Error)]
pub enum UserError {
    /// The database.
    #[error("user database: {0}")]
    Db(#[from] rusqlite::Error),
    /// A bad name, password or role.
    #[error("{0}")]
    Invalid(String),
    /// The name is taken.
    #[error("user {0:?} exists already")]
    Exists(String),
    /// The database was written by a newer version.
    #[error("user database schema {found} is newer than this gateway's ({SCHEMA_VERSION})")]
    NewerSchema {
        /// The file's version.
        found: i32,
    },
    /// Hashing failed.
    #[error("password hashing: {0}")]
    Hash(String),
}

/// Checks a login name: 1–64 of `A–Z a–z 0–9 . _ -`.
pub fn check_name(name: &str) -> Result<(), UserError> {
    let ok = (1..=64).contains(&name.len())
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(UserError::Invalid(format!("user name {name:?}: 1–64 letters, digits, '.', '_' or '-'")))
    }
}

fn check_password(password: &str) -> Result<(), UserError> {
    let n = password.chars().count();
    if n < MIN_PASSWORD_CHARS {
        return Err(UserError::Invalid(format!("password: at least {MIN_PASSWORD_CHARS} characters, got {n}")));
    }
    if password.len() > 1024 {
        return Err(UserError::Invalid("password: at most 1024 bytes".into()));
    }
    Ok(())
}

/// The account store.
pub struct UserStore {
    conn: Connection,
    /// Verified against when the user does not exist, so that a wrong name takes as long as a
    /// wrong password.
    decoy: String,
}

impl UserStore {
    /// Opens (creating) the file at `path`.
    pub fn open(path: &Path) -> Result<UserStore, UserError> {
        let decoy = hash("decoy password, never a user's")?;
        Ok(UserStore { conn: connect(path)?, decoy })
    }

    /// A store in memory (tests).
    pub fn in_memory() -> Result<UserStore, UserError> {
        Self::with(Connection::open_in_memory()?)
    }

    fn with(conn: Connection) -> Result<UserStore, UserError> {
        migrate(&conn)?;
        let decoy = hash("decoy password, never a user's")?;
        Ok(UserStore { conn, decoy })
    }

    /// Creates `name` with `role` and `password`.
    pub fn add(&mut self, name: &str, role: Role, password: &str, now_ns: i64) -> Result<(), UserError> {
        check_name(name)?;
        check_password(password)?;
        let h = hash(password)?;
        let inserted = self.conn.execute(
            "INSERT OR IGNORE INTO users (name, role, hash, created_ns) VALUES (?1, ?2, ?3, ?4)",
            params![name, role.as_str(), h, now_ns],
        )?;
        if inserted == 0 {
            return Err(UserError::Exists(name.into()));
        }
        Ok(())
    }

    /// The user when `password` is theirs; `None` for a wrong name or password (the same work
    /// either way).
    pub fn verify(&self, name: &str, password: &str) -> Result<Option<User>, UserError> {
        let row: Option<(String, String)> = self
            .conn
            .query_row("SELECT role, hash FROM users WHERE name = ?1", [name], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let (role, stored) = match &row {
            Some((role, h)) => (Some(role.as_str()), h.as_str()),
            None => (None, self.decoy.as_str()),
        };
        let parsed = PasswordHash::new(stored).map_err(|e| UserError::Hash(e.to_string()))?;
        let matches = Argon2::default().verify_password(password.as_bytes(), &parsed).is_ok();
        match (role, matches) {
            (Some(role), true) => Ok(Some(User { name: name.into(), role: Role::parse(role)? })),
            _ => Ok(None),
        }
    }

    /// How many users have `role`.
    pub fn count(&self, role: Role) -> Result<usize, UserError> {
        let n: i64 =
            self.conn.query_row("SELECT COUNT(*) FROM users WHERE role = ?1", [role.as_str()], |r| r.get(0))?;
        Ok(usize::try_from(n).unwrap_or(0))
    }

    /// Appends an audit row.
    pub fn audit(&self, e: &AuditEntry) -> Result<(), UserError> {
        self.conn.execute(
            "INSERT INTO audit (t_ns, user, action, detail, outcome) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![e.t_ns, e.user, e.action, e.detail, e.outcome],
        )?;
        Ok(())
    }

    /// The latest `limit` audit rows, newest first.
    pub fn audit_log(&self, limit: usize) -> Result<Vec<AuditEntry>, UserError> {
        let mut q =
            self.conn.prepare("SELECT t_ns, user, action, detail, outcome FROM audit ORDER BY id DESC LIMIT ?1")?;
        let rows = q.query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| {
            Ok(AuditEntry {
                t_ns: r.get(0)?,
                user: r.get(1)?,
                action: r.get(2)?,
                detail: r.get(3)?,
                outcome: r.get(4)?,
            })
        })?;
        Ok(rows.collect::<Result<Vec<_>, _>>()?)
    }
}

/// Opens `path` in WAL mode with the current schema.
fn connect(path: &Path) -> Result<Connection, UserError> {
    let conn = Connection::open(path)?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    migrate(&conn)?;
    Ok(conn)
}

fn migrate(conn: &Connection) -> Result<(), UserError> {
    conn.busy_timeout(std::time::Duration::from_secs(2))?;
    let version: i32 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if version > SCHEMA_VERSION {
        return Err(UserError::NewerSchema { found: version });
    }
    if version < 1 {
        conn.execute_batch(
            "BEGIN;
             CREATE TABLE users (
                name TEXT PRIMARY KEY,
                role TEXT NOT NULL,
                hash TEXT NOT NULL,
                created_ns INTEGER NOT NULL
             );
             CREATE TABLE audit (
                id INTEGER PRIMARY KEY,
                t_ns INTEGER NOT NULL,
                user TEXT NOT NULL,
                action TEXT NOT NULL,
                detail TEXT NOT NULL,
                outcome TEXT NOT NULL
             );
             CREATE TABLE exams (
                exam_id TEXT PRIMARY KEY,
                finished_ns INTEGER NOT NULL,
                report TEXT NOT NULL
             );
             PRAGMA user_version = 1;
             COMMIT;",
        )?;
    }
    if version < 2 {
        // v2: the report page's best frame (the preview JPEG with its overlay).
        conn.execute_batch(
            "BEGIN;
             ALTER TABLE exams ADD COLUMN best_jpeg BLOB;
             PRAGMA user_version = 2;
             COMMIT;",
        )?;
    }
    Ok(())
}

/// The exam reports the gateway has seen (`exam/report`), as JSON.
pub struct ExamHistory {
    conn: Connection,
}

impl ExamHistory {
    /// Opens (creating) the gateway's file at `path`.
    pub fn open(path: &Path) -> Result<ExamHistory, UserError> {
        Ok(ExamHistory { conn: connect(path)? })
    }

    /// A history in memory (tests).
    pub fn in_memory() -> Result<ExamHistory, UserError> {
        let conn = Connection::open_in_memory()?;
        migrate(&conn)?;
        Ok(ExamHistory { conn })
    }

    /// Records (or replaces) the report of `exam_id` and its best frame (a JPEG), if any.
    pub fn record(
        &self,
        exam_id: &str,
        finished_ns: i64,
        report: &serde_json::Value,
        best_jpeg: Option<&[u8]>,
    ) -> Result<(), UserError> {
        self.conn.execute(
            "INSERT OR REPLACE INTO exams (exam_id, finished_ns, report, best_jpeg) VALUES (?1, ?2, ?3, ?4)",
            params![exam_id, finished_ns, report.to_string(), best_jpeg],
        )?;
        Ok(())
    }

    /// The best frame of `exam_id` (JPEG), when one was kept.
    pub fn best_frame(&self, exam_id: &str) -> Result<Option<Vec<u8>>, UserError> {
        let b: Option<Option<Vec<u8>>> = self
            .conn
            .query_row("SELECT best_jpeg FROM exams WHERE exam_id = ?1", [exam_id], |r| r.get(0))
            .optional()?;
        Ok(b.flatten())
    }

    /// The latest `limit` reports, newest first.
    pub fn list(&self, limit: usize) -> Result<Vec<serde_json::Value>, UserError> {
        let mut q = self.conn.prepare("SELECT report FROM exams ORDER BY finished_ns DESC LIMIT ?1")?;
        let rows = q.query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| r.get::<_, String>(0))?;
        Ok(rows.filter_map(Result::ok).filter_map(|t| serde_json::from_str(&t).ok()).collect())
    }

    /// The report of `exam_id`.
    pub fn get(&self, exam_id: &str) -> Result<Option<serde_json::Value>, UserError> {
        let t: Option<String> =
            self.conn.query_row("SELECT report FROM exams WHERE exam_id = ?1", [exam_id], |r| r.get(0)).optional()?;
        Ok(t.and_then(|t| serde_json::from_str(&t).ok()))
    }
}

fn hash(password: &str) -> Result<String, UserError> {
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| UserError::Hash(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_verify_only_for_their_user_and_are_not_stored() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("users.sqlite");
        {
            let mut s = UserStore::open(&path).unwrap();
            s.add("dr.rossi", Role::Operator, "correct horse battery", 1).unwrap();
            s.add("nurse-1", Role::Viewer, "another long secret", 2).unwrap();
            assert!(matches!(s.add("dr.rossi", Role::Viewer, "whatever it is", 3), Err(UserError::Exists(_))));
        }
        let s = UserStore::open(&path).unwrap();
        let u = s.verify("dr.rossi", "correct horse battery").unwrap().unwrap();
        assert_eq!(u, User { name: "dr.rossi".into(), role: Role::Operator });
        assert_eq!(s.verify("dr.rossi", "correct horse batterY").unwrap(), None);
        assert_eq!(s.verify("nobody", "correct horse battery").unwrap(), None);
        assert_eq!(s.verify("nurse-1", "another long secret").unwrap().unwrap().role, Role::Viewer);
        assert_eq!((s.count(Role::Operator).unwrap(), s.count(Role::Viewer).unwrap()), (1, 1));
        let stored: String =
            s.conn.query_row("SELECT hash FROM users WHERE name = 'dr.rossi'", [], |r| r.get(0)).unwrap();
        assert!(stored.starts_with("$argon2id$") && !stored.contains("horse"), "{stored}");
    }

    #[test]
    fn bad_names_passwords_and_schemas_are_named() {
        let mut s = UserStore::in_memory().unwrap();
        let e = s.add("a b", Role::Viewer, "long enough pw", 1).unwrap_err().to_string();
        assert!(e.contains("user name"), "{e}");
        let e = s.add("ok", Role::Viewer, "short", 1).unwrap_err().to_string();
        assert!(e.contains("at least 10"), "{e}");
        assert!(Role::parse("admin").unwrap_err().to_string().contains("viewer"));
        s.audit(&AuditEntry {
            t_ns: 5,
            user: "ok".into(),
            action: "exam.start".into(),
            detail: "P-1".into(),
            outcome: "ok".into(),
        })
        .unwrap();
        assert_eq!(s.audit_log(10).unwrap()[0].action, "exam.start");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("u.sqlite");
        Connection::open(&path).unwrap().execute_batch("PRAGMA user_version = 9;").unwrap();
        assert!(matches!(UserStore::open(&path), Err(UserError::NewerSchema { found: 9 })));
    }

    #[test]
    fn the_history_keeps_reports_newest_first_next_to_the_users() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gateway.sqlite");
        let mut users = UserStore::open(&path).unwrap();
        let h = ExamHistory::open(&path).unwrap();
        h.record("EX-1", 10, &serde_json::json!({"exam_id": "EX-1"}), None).unwrap();
        h.record("EX-2", 20, &serde_json::json!({"exam_id": "EX-2", "outcome": "measured"}), Some(b"jpeg")).unwrap();
        users.add("op", Role::Operator, "operator password", 1).unwrap();
        let again = ExamHistory::open(&path).unwrap();
        let ids: Vec<String> =
            again.list(10).unwrap().iter().map(|r| r["exam_id"].as_str().unwrap().to_owned()).collect();
        assert_eq!(ids, ["EX-2", "EX-1"]);
        assert_eq!(again.get("EX-2").unwrap().unwrap()["outcome"], "measured");
        assert!(again.get("EX-3").unwrap().is_none());
        assert_eq!(again.best_frame("EX-2").unwrap().as_deref(), Some(&b"jpeg"[..]));
        assert_eq!(again.best_frame("EX-1").unwrap(), None);
    }

    #[test]
    fn a_version_1_file_is_migrated_keeping_its_reports() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v1.sqlite");
        let c = Connection::open(&path).unwrap();
        c.execute_batch(
            "CREATE TABLE users (name TEXT PRIMARY KEY, role TEXT NOT NULL, hash TEXT NOT NULL, created_ns INTEGER NOT NULL);
             CREATE TABLE audit (id INTEGER PRIMARY KEY, t_ns INTEGER NOT NULL, user TEXT NOT NULL, action TEXT NOT NULL, detail TEXT NOT NULL, outcome TEXT NOT NULL);
             CREATE TABLE exams (exam_id TEXT PRIMARY KEY, finished_ns INTEGER NOT NULL, report TEXT NOT NULL);
             INSERT INTO exams VALUES ('EX-OLD', 1, '{\"exam_id\": \"EX-OLD\"}');
             PRAGMA user_version = 1;",
        )
        .unwrap();
        drop(c);
        let h = ExamHistory::open(&path).unwrap();
        assert_eq!(h.get("EX-OLD").unwrap().unwrap()["exam_id"], "EX-OLD");
        assert_eq!(h.best_frame("EX-OLD").unwrap(), None);
    }
}

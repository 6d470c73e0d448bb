//! The gateway's SQLite file (WAL; created owner-only, 0600, with its `-wal` and `-shm`):
//! accounts — passwords stored as argon2id PHC strings (salt from the OS), roles `viewer` and
//! `operator`, a `generation` that changes with the password —, one audit row per command with
//! who, when and what came of it, and the exam reports seen ([`ExamHistory`]). Pure of the
//! network; time comes in as an argument.
//!
//! The audit log is bounded against floods: a user name that is not a valid name is stored as
//! `<invalid name, N bytes>`, other texts are cut at [`MAX_AUDIT_TEXT`] bytes, and repeated
//! refusals can be folded into one row with a `count` ([`UserStore::audit_coalesced`]).
//!
//! The last operator can be neither deleted nor demoted: the gateway would otherwise create a
//! new `operator` with a random password at its next start, and until then nobody could reset
//! the e-stop from the dashboard.

use std::path::Path;

use argon2::Argon2;
use argon2::password_hash::rand_core::{OsRng, RngCore};
use argon2::password_hash::{PasswordHash, PasswordHasher, SaltString};
use rusqlite::{Connection, OptionalExtension, params};

/// Schema version this code writes (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i32 = 4;

/// Longest audit detail or outcome stored, bytes (longer ones are cut, their length noted).
pub const MAX_AUDIT_TEXT: usize = 256;

/// The user of an audit row folded from refusals naming different users.
pub const VARIOUS_NAMES: &str = "<various names>";

/// How many of the newest audit rows [`UserStore::audit_coalesced`] looks at.
const COALESCE_ROWS: i64 = 32;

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
    /// Changes with the password (random at creation, so a re-created name differs too): a
    /// session made under another generation has ended.
    pub generation: i64,
}

/// One account as `aorta gateway user list` shows it (never the hash).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Account {
    /// Login name.
    pub name: String,
    /// Role.
    pub role: Role,
    /// When it was created, ns since the epoch.
    pub created_ns: i64,
}

/// A login to decide: read under the store's lock (fast), verified outside it (argon2 is slow,
/// see [`LoginCheck::verify`]). No `Debug`: it holds a password hash.
pub struct LoginCheck {
    name: String,
    /// Role and generation, when the account exists.
    account: Option<(Role, i64)>,
    /// The account's hash, or the decoy.
    hash: String,
}

impl LoginCheck {
    /// Whether the account exists.
    pub fn exists(&self) -> bool {
        self.account.is_some()
    }

    /// The user when `password` is theirs; `None` for a wrong name or password (the same work
    /// either way: an unknown name is verified against the decoy).
    pub fn verify(self, password: &str) -> Result<Option<User>, UserError> {
        let parsed = PasswordHash::new(&self.hash).map_err(|e| UserError::Hash(e.to_string()))?;
        let matches = password_matches(password.as_bytes(), &parsed)?;
        Ok(match (self.account, matches) {
            (Some((role, generation)), true) => Some(User { name: self.name, role, generation }),
            _ => None,
        })
    }
}

thread_local! {
    /// argon2's working memory (`m_cost` blocks of 1 KiB: 19 MiB by default), one per thread and
    /// kept: allocating it per check leaves each thread's freed block resident in its malloc
    /// arena, which grew the gateway by hundreds of megabytes under a login flood.
    static ARGON2_BLOCKS: std::cell::RefCell<Vec<argon2::Block>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Whether `password` hashes to `stored` (a PHC string's parameters, salt and output) — what
/// `PasswordVerifier::verify_password` does, in this thread's kept working memory. The outputs
/// are compared in constant time (`password_hash::Output`'s equality).
fn password_matches(password: &[u8], stored: &PasswordHash<'_>) -> Result<bool, UserError> {
    let bad = |e: &dyn std::fmt::Display| UserError::Hash(e.to_string());
    let params = argon2::Params::try_from(stored).map_err(|e| bad(&e))?;
    let algorithm = argon2::Algorithm::try_from(stored.algorithm).map_err(|e| bad(&e))?;
    let version = stored.version.map(argon2::Version::try_from).transpose().map_err(|e| bad(&e))?.unwrap_or_default();
    let (Some(salt), Some(expected)) = (stored.salt, stored.hash) else {
        return Err(UserError::Hash("a stored hash without its salt or output".into()));
    };
    let mut salt_buf = [0u8; 64];
    let salt = salt.decode_b64(&mut salt_buf).map_err(|e| bad(&e))?;
    let mut out = vec![0u8; expected.len()];
    let blocks = params.block_count();
    ARGON2_BLOCKS
        .with_borrow_mut(|memory| {
            memory.resize(blocks, argon2::Block::default());
            Argon2::new(algorithm, version, params).hash_password_into_with_memory(
                password,
                salt,
                &mut out,
                &mut memory[..blocks],
            )
        })
        .map_err(|e| bad(&e))?;
    Ok(argon2::password_hash::Output::new(&out).map_err(|e| bad(&e))? == expected)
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
    /// How many times it happened (refusals in a burst are one row).
    pub count: i64,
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
    /// No such user.
    #[error("no user {0:?}")]
    Unknown(String),
    /// Deleting or demoting would leave no operator.
    #[error("user {0:?} is the last operator: make another user an operator first")]
    LastOperator(String),
    /// Creating the file.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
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
        // Random, so that a deleted and re-created name does not revive the old sessions;
        // 62 bits leave room for every increment.
        let generation = (OsRng.next_u64() >> 2) as i64;
        let inserted = self.conn.execute(
            "INSERT OR IGNORE INTO users (name, role, hash, created_ns, generation) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![name, role.as_str(), h, now_ns, generation],
        )?;
        if inserted == 0 {
            return Err(UserError::Exists(name.into()));
        }
        Ok(())
    }

    /// Deletes `name` (its sessions end at their next request); never the last operator.
    pub fn delete(&mut self, name: &str) -> Result<(), UserError> {
        let deleted = self.conn.execute(
            "DELETE FROM users WHERE name = ?1
             AND (role != 'operator' OR (SELECT COUNT(*) FROM users WHERE role = 'operator') > 1)",
            [name],
        )?;
        if deleted == 0 {
            return Err(self.why_unchanged(name)?);
        }
        Ok(())
    }

    /// Sets the password of `name` and bumps its generation (its sessions end).
    pub fn set_password(&mut self, name: &str, password: &str) -> Result<(), UserError> {
        check_password(password)?;
        let h = hash(password)?;
        let changed = self
            .conn
            .execute("UPDATE users SET hash = ?2, generation = generation + 1 WHERE name = ?1", params![name, h])?;
        if changed == 0 {
            return Err(UserError::Unknown(name.into()));
        }
        Ok(())
    }

    /// Gives `name` `role` (its sessions use it from their next request); never demotes the last
    /// operator.
    pub fn set_role(&mut self, name: &str, role: Role) -> Result<(), UserError> {
        let changed = self.conn.execute(
            "UPDATE users SET role = ?2 WHERE name = ?1
             AND (?2 = 'operator' OR role != 'operator' OR (SELECT COUNT(*) FROM users WHERE role = 'operator') > 1)",
            params![name, role.as_str()],
        )?;
        if changed == 0 {
            return Err(self.why_unchanged(name)?);
        }
        Ok(())
    }

    /// Why a delete or demotion of `name` changed nothing: no such user, or the last operator.
    fn why_unchanged(&self, name: &str) -> Result<UserError, UserError> {
        Ok(if self.user(name)?.is_some() {
            UserError::LastOperator(name.into())
        } else {
            UserError::Unknown(name.into())
        })
    }

    /// Every account, by name.
    pub fn list(&self) -> Result<Vec<Account>, UserError> {
        let mut q = self.conn.prepare("SELECT name, role, created_ns FROM users ORDER BY name")?;
        let rows = q.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?, r.get(2)?)))?;
        rows.map(|row| {
            let (name, role, created_ns) = row?;
            Ok(Account { name, role: Role::parse(&role)?, created_ns })
        })
        .collect()
    }

    /// The account `name` as stored now (role and generation), if it exists.
    pub fn user(&self, name: &str) -> Result<Option<User>, UserError> {
        let row: Option<(String, i64)> = self
            .conn
            .query_row("SELECT role, generation FROM users WHERE name = ?1", [name], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        row.map(|(role, generation)| Ok(User { name: name.into(), role: Role::parse(&role)?, generation })).transpose()
    }

    /// What a login of `name` needs, read now (quick); [`LoginCheck::verify`] does the slow part.
    pub fn login_check(&self, name: &str) -> Result<LoginCheck, UserError> {
        // An invalid name cannot exist: no query with a huge parameter.
        let row: Option<(String, String, i64)> = if check_name(name).is_ok() {
            self.conn
                .query_row("SELECT role, hash, generation FROM users WHERE name = ?1", [name], |r| {
                    Ok((r.get(0)?, r.get(1)?, r.get(2)?))
                })
                .optional()?
        } else {
            None
        };
        Ok(match row {
            Some((role, hash, generation)) => {
                LoginCheck { name: name.into(), account: Some((Role::parse(&role)?, generation)), hash }
            }
            None => LoginCheck { name: name.into(), account: None, hash: self.decoy.clone() },
        })
    }

    /// The user when `password` is theirs; `None` for a wrong name or password (the same work
    /// either way).
    pub fn verify(&self, name: &str, password: &str) -> Result<Option<User>, UserError> {
        self.login_check(name)?.verify(password)
    }

    /// How many users have `role`.
    pub fn count(&self, role: Role) -> Result<usize, UserError> {
        let n: i64 =
            self.conn.query_row("SELECT COUNT(*) FROM users WHERE role = ?1", [role.as_str()], |r| r.get(0))?;
        Ok(usize::try_from(n).unwrap_or(0))
    }

    /// Appends an audit row (its texts bounded, see the module doc).
    pub fn audit(&self, e: &AuditEntry) -> Result<(), UserError> {
        self.conn.execute(
            "INSERT INTO audit (t_ns, user, action, detail, outcome, count) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![e.t_ns, audit_name(&e.user), clip(&e.action), clip(&e.detail), clip(&e.outcome), e.count],
        )?;
        Ok(())
    }

    /// Like [`UserStore::audit`], but when one of the newest rows has the same action, detail
    /// and outcome and is from `since_ns` or later, adds `e.count` to that row instead (its
    /// time stays the first one's; its user becomes [`VARIOUS_NAMES`] when they differ): a
    /// flood of refusals is one row.
    pub fn audit_coalesced(&self, e: &AuditEntry, since_ns: i64) -> Result<(), UserError> {
        let (action, detail, outcome) = (clip(&e.action), clip(&e.detail), clip(&e.outcome));
        let folded = self.conn.execute(
            "UPDATE audit SET count = count + ?1,
                              user = CASE WHEN user = ?2 THEN user ELSE ?3 END
             WHERE id = (SELECT id FROM audit
                         WHERE id > (SELECT COALESCE(MAX(id), 0) FROM audit) - ?4
                           AND action = ?5 AND detail = ?6 AND outcome = ?7 AND t_ns >= ?8
                         ORDER BY id DESC LIMIT 1)",
            params![e.count, audit_name(&e.user), VARIOUS_NAMES, COALESCE_ROWS, action, detail, outcome, since_ns],
        )?;
        if folded == 0 {
            self.audit(e)?;
        }
        Ok(())
    }

    /// The latest `limit` audit rows, newest first.
    pub fn audit_log(&self, limit: usize) -> Result<Vec<AuditEntry>, UserError> {
        let mut q = self
            .conn
            .prepare("SELECT t_ns, user, action, detail, outcome, count FROM audit ORDER BY id DESC LIMIT ?1")?;
        let rows = q.query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| {
            Ok(AuditEntry {
                t_ns: r.get(0)?,
                user: r.get(1)?,
                action: r.get(2)?,
                detail: r.get(3)?,
                outcome: r.get(4)?,
                count: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<Result<Vec<_>, _>>()?)
    }
}

/// A user name as the audit log stores it: anything but a valid name (a flood's 16 KB junk)
/// becomes a short placeholder with its length.
fn audit_name(name: &str) -> String {
    if check_name(name).is_ok() { name.to_owned() } else { format!("<invalid name, {} bytes>", name.len()) }
}

/// `text` cut to [`MAX_AUDIT_TEXT`] bytes (on a character boundary), its length noted.
fn clip(text: &str) -> String {
    if text.len() <= MAX_AUDIT_TEXT {
        return text.to_owned();
    }
    let mut end = MAX_AUDIT_TEXT;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… ({} bytes)", &text[..end], text.len())
}

/// Opens `path` in WAL mode with the current schema. The file and its `-wal` and `-shm` are
/// the owner's only: they hold password hashes and the audit log.
fn connect(path: &Path) -> Result<Connection, UserError> {
    let private = || aorta_runtime::files::private_database(path);
    private().map_err(|source| UserError::File { path: path.display().to_string(), source })?;
    let conn = Connection::open(path)?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    migrate(&conn)?;
    // SQLite gives the -wal and -shm the database's mode; this also tightens an older
    // gateway's 0644 ones. Not fatal: the database itself is private already.
    if let Err(e) = private() {
        tracing::warn!("{}: cannot make its -wal/-shm owner-only: {e}", path.display());
    }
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
    if version < 3 {
        // v3: folded audit rows; session revocation (sessions made under another generation
        // have ended).
        conn.execute_batch(
            "BEGIN;
             ALTER TABLE audit ADD COLUMN count INTEGER NOT NULL DEFAULT 1;
             ALTER TABLE users ADD COLUMN generation INTEGER NOT NULL DEFAULT 0;
             PRAGMA user_version = 3;
             COMMIT;",
        )?;
    }
    if version < 4 {
        // v4: who started each exam, and the worklist patient it is of (issue 24).
        conn.execute_batch(
            "BEGIN;
             CREATE TABLE exam_starts (
                exam_id TEXT PRIMARY KEY,
                user TEXT NOT NULL,
                patient TEXT
             );
             PRAGMA user_version = 4;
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

    /// Records who started `exam_id` and, when it came from the worklist, the patient (JSON).
    pub fn started(&self, exam_id: &str, user: &str, patient: Option<&serde_json::Value>) -> Result<(), UserError> {
        self.conn.execute(
            "INSERT OR REPLACE INTO exam_starts (exam_id, user, patient) VALUES (?1, ?2, ?3)",
            params![exam_id, user, patient.map(|p| p.to_string())],
        )?;
        Ok(())
    }

    /// Who started `exam_id` and its worklist patient, when recorded.
    pub fn start_of(&self, exam_id: &str) -> Result<Option<(String, Option<serde_json::Value>)>, UserError> {
        let row: Option<(String, Option<String>)> = self
            .conn
            .query_row("SELECT user, patient FROM exam_starts WHERE exam_id = ?1", [exam_id], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })
            .optional()?;
        Ok(row.map(|(user, p)| (user, p.and_then(|p| serde_json::from_str(&p).ok()))))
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
    fn the_kept_memory_check_agrees_with_argon2s_own_verification() {
        use argon2::password_hash::PasswordVerifier;
        let stored = hash("correct horse battery").unwrap();
        let parsed = PasswordHash::new(&stored).unwrap();
        for (i, guess) in
            ["correct horse battery", "correct horse batterY", "", "correct horse battery "].iter().enumerate()
        {
            let ours = password_matches(guess.as_bytes(), &parsed).unwrap();
            let theirs = Argon2::default().verify_password(guess.as_bytes(), &parsed).is_ok();
            assert_eq!(ours, theirs, "{guess:?}");
            assert_eq!(ours, i == 0, "{guess:?}");
        }
        // Twice on the same thread: the kept memory is reused, the answer the same.
        assert!(password_matches(b"correct horse battery", &parsed).unwrap());
        let broken = PasswordHash::new("$argon2id$v=19$m=19456,t=2,p=1$c2FsdHNhbHQ").unwrap();
        assert!(password_matches(b"x", &broken).is_err(), "no output to compare with");
    }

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
        assert_eq!((u.name.as_str(), u.role), ("dr.rossi", Role::Operator));
        assert_eq!(s.user("dr.rossi").unwrap(), Some(u));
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
            count: 1,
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

    #[test]
    fn delete_passwd_role_and_list_manage_accounts_and_keep_an_operator() {
        let mut s = UserStore::in_memory().unwrap();
        s.add("op", Role::Operator, "operator password", 10).unwrap();
        s.add("nurse", Role::Viewer, "viewer password", 20).unwrap();
        let listed = s.list().unwrap();
        assert_eq!(
            listed,
            [
                Account { name: "nurse".into(), role: Role::Viewer, created_ns: 20 },
                Account { name: "op".into(), role: Role::Operator, created_ns: 10 }
            ]
        );

        // A new password works, the old one does not, and the generation moved on.
        let before = s.user("op").unwrap().unwrap().generation;
        s.set_password("op", "a new operator password").unwrap();
        assert_eq!(s.verify("op", "operator password").unwrap(), None);
        let after = s.verify("op", "a new operator password").unwrap().unwrap();
        assert_eq!(after.generation, before + 1);
        assert!(s.set_password("op", "short").unwrap_err().to_string().contains("at least 10"));

        // The last operator stays; with a second one the first may go.
        let e = s.delete("op").unwrap_err();
        assert!(matches!(e, UserError::LastOperator(_)) && e.to_string().contains("\"op\""), "{e}");
        assert!(matches!(s.set_role("op", Role::Viewer), Err(UserError::LastOperator(_))));
        s.set_role("nurse", Role::Operator).unwrap();
        s.set_role("op", Role::Viewer).unwrap();
        assert_eq!(s.user("op").unwrap().unwrap().role, Role::Viewer);
        s.delete("op").unwrap();
        assert_eq!((s.user("op").unwrap(), s.verify("op", "a new operator password").unwrap()), (None, None));

        // Unknown users are named.
        for e in [s.delete("ghost"), s.set_password("ghost", "long enough pw"), s.set_role("ghost", Role::Viewer)] {
            let e = e.unwrap_err();
            assert!(matches!(e, UserError::Unknown(_)) && e.to_string().contains("\"ghost\""), "{e}");
        }

        // A re-created name is another generation: the old sessions stay ended.
        s.add("op", Role::Viewer, "operator password", 30).unwrap();
        assert_ne!(s.user("op").unwrap().unwrap().generation, after.generation);
    }

    #[test]
    fn audit_rows_bound_invalid_names_and_fold_bursts_of_refusals() {
        let s = UserStore::in_memory().unwrap();
        let refusal = |user: String, t_ns: i64| AuditEntry {
            t_ns,
            user,
            action: "login".into(),
            detail: "10.0.0.9".into(),
            outcome: "refused: rate limited".into(),
            count: 1,
        };
        let huge = "x".repeat(16_000);
        for t in 0..100 {
            s.audit_coalesced(&refusal(huge.clone(), 1000 + t), 1000).unwrap();
        }
        let log = s.audit_log(10).unwrap();
        assert_eq!(log.len(), 1, "{log:?}");
        assert_eq!((log[0].user.as_str(), log[0].count, log[0].t_ns), ("<invalid name, 16000 bytes>", 100, 1000));

        // Another name folds in as "various"; another address, or a later burst, is a new row.
        s.audit_coalesced(&refusal("op".into(), 2000), 1000).unwrap();
        s.audit_coalesced(&AuditEntry { detail: "10.0.0.7".into(), ..refusal("op".into(), 2000) }, 1000).unwrap();
        s.audit_coalesced(&refusal("op".into(), 9000), 5000).unwrap();
        let log = s.audit_log(10).unwrap();
        let rows: Vec<(&str, &str, i64)> = log.iter().map(|e| (e.user.as_str(), e.detail.as_str(), e.count)).collect();
        assert_eq!(rows, [("op", "10.0.0.9", 1), ("op", "10.0.0.7", 1), (VARIOUS_NAMES, "10.0.0.9", 101)]);

        // Long texts are cut.
        s.audit(&AuditEntry { detail: "é".repeat(1000), ..refusal("op".into(), 1) }).unwrap();
        let d = &s.audit_log(1).unwrap()[0].detail;
        assert!(d.len() < MAX_AUDIT_TEXT + 20 && d.ends_with("… (2000 bytes)"), "{d}");
    }

    #[test]
    fn a_version_2_file_is_migrated_to_the_current_schema_keeping_users_and_audit_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v2.sqlite");
        {
            let mut s = UserStore::open(&path).unwrap();
            s.add("op", Role::Operator, "operator password", 1).unwrap();
        }
        // Back to the v2 layout, as an older gateway left it.
        let c = Connection::open(&path).unwrap();
        c.execute_batch(
            "ALTER TABLE audit DROP COLUMN count; ALTER TABLE users DROP COLUMN generation; DROP TABLE exam_starts;
             INSERT INTO audit (t_ns, user, action, detail, outcome) VALUES (5, 'op', 'login', '', 'ok');
             PRAGMA user_version = 2;",
        )
        .unwrap();
        drop(c);
        let s = UserStore::open(&path).unwrap();
        let u = s.verify("op", "operator password").unwrap().unwrap();
        assert_eq!((u.role, u.generation), (Role::Operator, 0));
        assert_eq!(s.audit_log(5).unwrap()[0].count, 1);
        let v: i32 = s.conn.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
        assert_eq!(v, SCHEMA_VERSION);
        let history = ExamHistory::open(&path).unwrap();
        history.started("EX-1", "op", Some(&serde_json::json!({ "patient_id": "MRN-1" }))).unwrap();
        let (user, patient) = history.start_of("EX-1").unwrap().unwrap();
        assert_eq!((user.as_str(), patient.unwrap()["patient_id"].as_str()), ("op", Some("MRN-1")));
        assert_eq!(history.start_of("EX-2").unwrap(), None);
    }

    #[cfg(unix)]
    #[test]
    fn the_database_and_its_wal_files_are_owner_only() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gateway.sqlite");
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        let mut s = UserStore::open(&path).unwrap();
        s.add("op", Role::Operator, "operator password", 1).unwrap();
        let _history = ExamHistory::open(&path).unwrap();
        for p in [path.clone(), dir.path().join("gateway.sqlite-wal"), dir.path().join("gateway.sqlite-shm")] {
            assert_eq!(mode(&p), 0o600, "{}", p.display());
        }
        drop((s, _history));
        // An older gateway's world-readable file is tightened when opened.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let _s = UserStore::open(&path).unwrap();
        assert_eq!(mode(&path), 0o600);
    }
}

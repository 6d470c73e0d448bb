//! `aorta gateway user add|delete|passwd|role|list`: dashboard accounts in the gateway's
//! database. A running gateway sees every change at the user's next request: a deleted user's
//! or a changed password's sessions end, a new role applies at once. The last operator can be
//! neither deleted nor demoted (see `aorta_gateway::users`).

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use aorta_gateway::users::{Role, UserStore};

#[derive(clap::Subcommand)]
pub enum GatewayTool {
    /// Dashboard accounts.
    #[command(subcommand)]
    User(UserCommand),
}

#[derive(clap::Subcommand)]
pub enum UserCommand {
    /// Create an account. The password is read from standard input (one line), never from the
    /// command line, where other users of the machine could see it.
    Add {
        /// Login name (1–64 letters, digits, '.', '_', '-').
        name: String,
        /// What the user may do: watch (viewer) or also start/abort exams and reset the e-stop.
        #[arg(long, value_enum)]
        role: RoleArg,
        /// Read the password from standard input (required).
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        database: Database,
    },
    /// Delete an account; its sessions end at once. Never the last operator.
    Delete {
        /// Login name.
        name: String,
        #[command(flatten)]
        database: Database,
    },
    /// Set an account's password (one line on standard input); its sessions end at once.
    Passwd {
        /// Login name.
        name: String,
        /// Read the password from standard input (required).
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        database: Database,
    },
    /// Change an account's role; its sessions use the new one at once. Never demotes the last
    /// operator.
    Role {
        /// Login name.
        name: String,
        /// The new role.
        #[arg(long, value_enum)]
        role: RoleArg,
        #[command(flatten)]
        database: Database,
    },
    /// List the accounts: name, role, creation time (UTC). Never the password hashes.
    List {
        #[command(flatten)]
        database: Database,
    },
}

/// `--database`, shared by every user command.
#[derive(clap::Args)]
pub struct Database {
    /// The gateway's database (its `service.database`).
    #[arg(long = "database", value_name = "DATABASE", default_value = ".aorta/gateway.sqlite")]
    path: PathBuf,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum RoleArg {
    Viewer,
    Operator,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Role {
        match r {
            RoleArg::Viewer => Role::Viewer,
            RoleArg::Operator => Role::Operator,
        }
    }
}

/// Runs one `aorta gateway` tool; a failure (an unknown user, the last operator) is an error
/// naming it.
pub fn run(tool: GatewayTool) -> anyhow::Result<ExitCode> {
    let GatewayTool::User(command) = tool;
    match command {
        UserCommand::Add { name, role, password_stdin, database } => {
            let password = read_password(password_stdin)?;
            let db = &database.path;
            if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("--database {}", db.display()))?;
            }
            let mut users = UserStore::open(db).with_context(|| format!("--database {}", db.display()))?;
            let role = Role::from(role);
            users.add(&name, role, &password, aorta_runtime::now_ns() as i64)?;
            eprintln!("user {name:?} added as {} to {}", role.as_str(), db.display());
        }
        UserCommand::Delete { name, database } => {
            existing(&database.path)?.delete(&name)?;
            eprintln!("user {name:?} deleted from {}", database.path.display());
        }
        UserCommand::Passwd { name, password_stdin, database } => {
            let password = read_password(password_stdin)?;
            existing(&database.path)?.set_password(&name, &password)?;
            eprintln!("password of {name:?} changed in {}; its sessions have ended", database.path.display());
        }
        UserCommand::Role { name, role, database } => {
            let role = Role::from(role);
            existing(&database.path)?.set_role(&name, role)?;
            eprintln!("user {name:?} is now {} in {}", role.as_str(), database.path.display());
        }
        UserCommand::List { database } => {
            for a in existing(&database.path)?.list()? {
                println!("{}\t{}\t{}", a.name, a.role.as_str(), utc(a.created_ns));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The password: one line on standard input, never an argument (other users of the machine
/// could read it).
fn read_password(password_stdin: bool) -> anyhow::Result<String> {
    if !password_stdin {
        anyhow::bail!("pass the password on standard input with --password-stdin (never as an argument)");
    }
    let mut password = String::new();
    std::io::stdin().lock().read_line(&mut password).context("reading the password from standard input")?;
    Ok(password.trim_end_matches(['\n', '\r']).to_owned())
}

/// The store at `db`, which must exist: a typo in `--database` must not create an empty one.
fn existing(db: &Path) -> anyhow::Result<UserStore> {
    if !db.is_file() {
        anyhow::bail!("--database {}: no such file (the gateway creates it when it first starts)", db.display());
    }
    UserStore::open(db).with_context(|| format!("--database {}", db.display()))
}

/// `ns` since the epoch as `YYYY-MM-DD HH:MM:SS UTC`.
fn utc(ns: i64) -> String {
    let s = ns.div_euclid(1_000_000_000);
    let (days, secs) = (s.div_euclid(86_400), s.rem_euclid(86_400));
    let d = aorta_router::certs::Date::from_unix_days(days);
    format!("{:04}-{:02}-{:02} {:02}:{:02}:{:02} UTC", d.year, d.month, d.day, secs / 3600, secs % 3600 / 60, secs % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn creation_times_print_as_utc_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(951_782_400_000_000_000), "2000-02-29 00:00:00 UTC");
        assert_eq!(utc(1_767_225_599_999_999_999), "2025-12-31 23:59:59 UTC");
    }
}

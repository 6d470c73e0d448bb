//! `aorta gateway user add`: dashboard accounts in the gateway's database.

use std::io::BufRead;
use std::path::PathBuf;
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
        /// The gateway's database (its `service.database`).
        #[arg(long, default_value = ".aorta/gateway.sqlite")]
        database: PathBuf,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum RoleArg {
    Viewer,
    Operator,
}

pub fn run(tool: GatewayTool) -> anyhow::Result<ExitCode> {
    let GatewayTool::User(UserCommand::Add { name, role, password_stdin, database }) = tool;
    if !password_stdin {
        anyhow::bail!("pass the password on standard input with --password-stdin (never as an argument)");
    }
    let mut password = String::new();
    std::io::stdin().lock().read_line(&mut password).context("reading the password from standard input")?;
    let password = password.trim_end_matches(['\n', '\r']);
    if let Some(dir) = database.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("--database {}", database.display()))?;
    }
    let mut users = UserStore::open(&database).with_context(|| format!("--database {}", database.display()))?;
    let role = match role {
        RoleArg::Viewer => Role::Viewer,
        RoleArg::Operator => Role::Operator,
    };
    users.add(&name, role, password, aorta_runtime::now_ns() as i64)?;
    eprintln!("user {name:?} added as {} to {}", role.as_str(), database.display());
    Ok(ExitCode::SUCCESS)
}

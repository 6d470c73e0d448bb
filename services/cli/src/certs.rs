//! `aorta certs`: the clinic's CA and one certificate per zenoh identity, as PEM files.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use aorta_router::certs::{CertSettings, DEFAULT_IDENTITIES, Date, ExistingCa, IssuedCertificate, issue};

#[derive(clap::Args)]
pub struct CertsArgs {
    /// Folder for the PEM files: `ca.pem`, `ca.key`, `<identity>.pem`, `<identity>.key`. An
    /// existing `ca.pem` + `ca.key` there is used to issue more certificates.
    #[arg(long, default_value = "certs")]
    out: PathBuf,
    /// Identity (certificate common name) to issue, repeatable; default: router, robot,
    /// perception, planner, mpc, tracker, gateway, recorder, monitor.
    #[arg(long = "identity", value_name = "NAME")]
    identities: Vec<String>,
    /// Address or DNS name the services use to reach the router, repeatable (the router
    /// certificate's subject alternative names; clients check it).
    #[arg(long = "router-name", value_name = "IP|DNS", default_values_t = ["127.0.0.1".to_owned(), "localhost".to_owned()])]
    router_names: Vec<String>,
    /// Validity of the issued certificates, days (a new CA: ten times as long).
    #[arg(long, default_value_t = 825)]
    days: u32,
    /// Common name of a new CA.
    #[arg(long, default_value = "aorta clinic CA")]
    ca_name: String,
    /// Replace existing certificates of the listed identities.
    #[arg(long)]
    force: bool,
}

fn today() -> anyhow::Result<Date> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .context("the system clock is before 1970")?
        .as_secs();
    Ok(Date::from_unix_days((secs / 86_400) as i64))
}

/// Writes `text` to a new file (`mode`), refusing to replace one unless `force`.
fn write(path: &Path, text: &str, mode: u32, force: bool) -> anyhow::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).mode(mode);
    if force {
        options.create(true).truncate(true);
    } else {
        options.create_new(true);
    }
    let mut f = options.open(path).with_context(|| {
        if path.exists() {
            format!("{} exists (use --force to replace it)", path.display())
        } else {
            format!("cannot create {}", path.display())
        }
    })?;
    f.write_all(text.as_bytes()).with_context(|| format!("cannot write {}", path.display()))
}

fn write_pair(out: &Path, name: &str, c: &IssuedCertificate, force: bool) -> anyhow::Result<()> {
    write(&out.join(format!("{name}.pem")), &c.certificate_pem, 0o644, force)?;
    write(&out.join(format!("{name}.key")), &c.private_key_pem, 0o600, force)
}

pub fn run(args: CertsArgs) -> anyhow::Result<ExitCode> {
    let identities = if args.identities.is_empty() {
        DEFAULT_IDENTITIES.iter().map(|s| (*s).to_owned()).collect()
    } else {
        args.identities
    };
    let settings = CertSettings {
        ca_common_name: args.ca_name,
        identities,
        router_names: args.router_names,
        validity_days: args.days,
    };
    settings.check()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let (ca_pem, ca_key) = (args.out.join("ca.pem"), args.out.join("ca.key"));
    let existing = match (ca_pem.exists(), ca_key.exists()) {
        (true, true) => Some(ExistingCa {
            certificate_pem: std::fs::read_to_string(&ca_pem)
                .with_context(|| format!("cannot read {}", ca_pem.display()))?,
            private_key_pem: std::fs::read_to_string(&ca_key)
                .with_context(|| format!("cannot read {}", ca_key.display()))?,
        }),
        (false, false) => None,
        (true, false) => {
            bail!("{} exists without {}: restore the CA key or start a new folder", ca_pem.display(), ca_key.display())
        }
        (false, true) => bail!(
            "{} exists without {}: restore the CA certificate or start a new folder",
            ca_key.display(),
            ca_pem.display()
        ),
    };
    if !args.force {
        for id in &settings.identities {
            for ext in ["pem", "key"] {
                let p = args.out.join(format!("{id}.{ext}"));
                if p.exists() {
                    bail!("{} exists (use --force to replace it)", p.display());
                }
            }
        }
    }
    let set = issue(&settings, existing.as_ref(), today()?).with_context(|| format!("CA in {}", args.out.display()))?;
    match &set.new_ca {
        Some(ca) => {
            write_pair(&args.out, "ca", ca, false)?;
            println!(
                "new CA {:?}: {} (keep ca.key offline once the PCs have their files)",
                settings.ca_common_name,
                ca_pem.display()
            );
        }
        None => println!("using the CA in {}", ca_pem.display()),
    }
    for c in &set.certificates {
        write_pair(&args.out, &c.identity, c, args.force)?;
        let extra = if c.identity == "router" {
            format!("  names: {}", settings.router_names.join(", "))
        } else {
            String::new()
        };
        println!("{:<12} {}/{}.pem  {}.key{extra}", c.identity, args.out.display(), c.identity, c.identity);
    }
    println!(
        "valid for {} days; copy ca.pem and one identity's pair to each PC ([zenoh.tls] in its service.toml)",
        settings.validity_days
    );
    Ok(ExitCode::SUCCESS)
}

//! The clinic's certificates: one CA and one certificate per zenoh identity (`aorta certs`).
//!
//! Every link between PCs is mutual TLS (zenoh's rustls transport): the router verifies each
//! client's certificate against the CA and the services verify the router's certificate and its
//! name. The router's access control ([`crate::acl`]) reads the client certificate's common
//! name, so the common name *is* the identity (`robot`, `mpc`, …). Keys are ECDSA P-256.
//!
//! Pure: the caller passes today's date and any existing CA, and writes the PEM text it gets
//! back (the CLI writes keys with mode 0600).

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};

/// The identities of a clinic deployment, in the order `aorta certs` issues them: the router,
/// the seven services, and `monitor` (a read-only observer: `aorta status`, the tests).
pub const DEFAULT_IDENTITIES: [&str; 9] =
    ["router", "robot", "perception", "planner", "mpc", "tracker", "gateway", "recorder", "monitor"];

/// What went wrong while issuing certificates.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    /// An identity name that cannot be a common name / file name.
    #[error("identity {0:?}: use 1–64 characters of a–z, 0–9, '-' and '_'")]
    BadIdentity(String),
    /// The same identity asked for twice.
    #[error("identity {0:?} is listed twice")]
    DuplicateIdentity(String),
    /// A router name that is neither an IP address nor a DNS name.
    #[error("router name {0:?} is neither an IP address nor a DNS name")]
    BadRouterName(String),
    /// Validity outside 1 day – 20 years.
    #[error("validity of {0} days: use 1 to 7300")]
    BadValidity(u32),
    /// The existing CA files do not parse or do not belong together.
    #[error("existing CA: {0}")]
    BadCa(String),
    /// rcgen refused the parameters.
    #[error("certificate generation: {0}")]
    Generate(#[from] rcgen::Error),
}

/// What to issue.
#[derive(Clone, Debug, PartialEq)]
pub struct CertSettings {
    /// Common name of the CA.
    pub ca_common_name: String,
    /// Identities to issue a certificate for (the common names).
    pub identities: Vec<String>,
    /// Names the services use to reach the router (IP addresses or DNS names): the subject
    /// alternative names of the `router` certificate, checked by every client on connect.
    pub router_names: Vec<String>,
    /// Validity of the issued certificates, days (the CA gets ten times as long).
    pub validity_days: u32,
}

impl Default for CertSettings {
    fn default() -> Self {
        Self {
            ca_common_name: "aorta clinic CA".to_owned(),
            identities: DEFAULT_IDENTITIES.iter().map(|s| (*s).to_owned()).collect(),
            router_names: vec!["127.0.0.1".to_owned(), "localhost".to_owned()],
            validity_days: 825,
        }
    }
}

impl CertSettings {
    /// Checks names and validity before any key is generated.
    pub fn check(&self) -> Result<(), CertError> {
        let mut seen = std::collections::BTreeSet::new();
        for id in &self.identities {
            let ok = (1..=64).contains(&id.len())
                && id.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
            if !ok {
                return Err(CertError::BadIdentity(id.clone()));
            }
            if !seen.insert(id.as_str()) {
                return Err(CertError::DuplicateIdentity(id.clone()));
            }
        }
        for name in &self.router_names {
            san(name)?;
        }
        if !(1..=7300).contains(&self.validity_days) {
            return Err(CertError::BadValidity(self.validity_days));
        }
        Ok(())
    }
}

/// A certificate and its private key, PEM.
#[derive(Clone, Debug)]
pub struct IssuedCertificate {
    /// The identity (common name).
    pub identity: String,
    /// The certificate (PEM).
    pub certificate_pem: String,
    /// The private key (PKCS#8 PEM).
    pub private_key_pem: String,
}

/// The CA and the certificates it issued.
#[derive(Clone, Debug)]
pub struct IssuedSet {
    /// The CA; `None` when an existing CA was used.
    pub new_ca: Option<IssuedCertificate>,
    /// One per requested identity.
    pub certificates: Vec<IssuedCertificate>,
}

/// An existing CA to issue more certificates with (a new PC joins the clinic).
#[derive(Clone, Debug)]
pub struct ExistingCa {
    /// The CA certificate (PEM).
    pub certificate_pem: String,
    /// The CA private key (PEM).
    pub private_key_pem: String,
}

/// A civil date (UTC): the first day a certificate is valid.
pub use aorta_proto::calendar::Date;

fn san(name: &str) -> Result<SanType, CertError> {
    if let Ok(ip) = name.parse::<std::net::IpAddr>() {
        return Ok(SanType::IpAddress(ip));
    }
    let dns_ok = !name.is_empty()
        && name.len() <= 253
        && name.split('.').all(|l| {
            (1..=63).contains(&l.len())
                && l.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !l.starts_with('-')
                && !l.ends_with('-')
        });
    if !dns_ok {
        return Err(CertError::BadRouterName(name.to_owned()));
    }
    name.to_owned().try_into().map(SanType::DnsName).map_err(|_| CertError::BadRouterName(name.to_owned()))
}

fn key_pair() -> Result<KeyPair, CertError> {
    Ok(KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)?)
}

fn params(common_name: &str, from: Date, days: i64) -> CertificateParams {
    let mut p = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, "aorta");
    dn.push(DnType::CommonName, common_name);
    p.distinguished_name = dn;
    p.not_before = rcgen::date_time_ymd(from.year, from.month, from.day);
    let until = from.plus_days(days);
    p.not_after = rcgen::date_time_ymd(until.year, until.month, until.day);
    p
}

/// Issues a certificate for every identity of `settings`, signed by `existing` or by a new CA.
///
/// Certificates are valid from the day before `today` (clocks of the clinic's PCs may lag)
/// for `validity_days`; a new CA for ten times as long. The `router` certificate carries
/// `settings.router_names` as subject alternative names and may serve (server auth) and
/// connect (client auth, routers linking to routers); every other identity is a client.
pub fn issue(settings: &CertSettings, existing: Option<&ExistingCa>, today: Date) -> Result<IssuedSet, CertError> {
    settings.check()?;
    let from = today.plus_days(-1);
    let days = i64::from(settings.validity_days);
    let (issuer, new_ca) = match existing {
        Some(ca) => {
            let key =
                KeyPair::from_pem(&ca.private_key_pem).map_err(|e| CertError::BadCa(format!("private key: {e}")))?;
            check_key_matches(ca, &key)?;
            let issuer = Issuer::from_ca_cert_pem(&ca.certificate_pem, key)
                .map_err(|e| CertError::BadCa(format!("certificate: {e}")))?;
            (issuer, None)
        }
        None => {
            let key = key_pair()?;
            let mut p = params(&settings.ca_common_name, from, days * 10);
            p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
            p.key_usages =
                vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
            let cert = p.self_signed(&key)?;
            let issued = IssuedCertificate {
                identity: settings.ca_common_name.clone(),
                certificate_pem: cert.pem(),
                private_key_pem: key.serialize_pem(),
            };
            (Issuer::new(p, key), Some(issued))
        }
    };
    let mut certificates = Vec::with_capacity(settings.identities.len());
    for id in &settings.identities {
        let key = key_pair()?;
        let mut p = params(id, from, days);
        p.is_ca = IsCa::ExplicitNoCa;
        p.use_authority_key_identifier_extension = true;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
        if id == "router" {
            p.extended_key_usages.push(ExtendedKeyUsagePurpose::ServerAuth);
            p.subject_alt_names = settings.router_names.iter().map(|n| san(n)).collect::<Result<_, _>>()?;
        }
        let cert = p.signed_by(&key, &issuer)?;
        certificates.push(IssuedCertificate {
            identity: id.clone(),
            certificate_pem: cert.pem(),
            private_key_pem: key.serialize_pem(),
        });
    }
    Ok(IssuedSet { new_ca, certificates })
}

/// The CA key must be the one the CA certificate was made for, or every certificate issued
/// with it fails verification at the first connection instead of here.
fn check_key_matches(ca: &ExistingCa, key: &KeyPair) -> Result<(), CertError> {
    let (_, pem) = x509_parser::pem::parse_x509_pem(ca.certificate_pem.as_bytes())
        .map_err(|e| CertError::BadCa(format!("certificate is not PEM: {e}")))?;
    let cert = pem.parse_x509().map_err(|e| CertError::BadCa(format!("certificate: {e}")))?;
    if !cert.is_ca() {
        return Err(CertError::BadCa("the certificate is not a CA (basic constraints)".to_owned()));
    }
    if cert.public_key().subject_public_key.data.as_ref() != key.public_key_raw() {
        return Err(CertError::BadCa("the private key does not belong to the CA certificate".to_owned()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(pem: &str) -> x509_parser::pem::Pem {
        x509_parser::pem::parse_x509_pem(pem.as_bytes()).expect("PEM").1
    }

    fn common_name(pem: &x509_parser::pem::Pem) -> String {
        let cert = pem.parse_x509().expect("X.509");
        cert.subject().iter_common_name().next().and_then(|cn| cn.as_str().ok()).expect("CN").to_owned()
    }

    const TODAY: Date = Date { year: 2026, month: 12, day: 13 };

    #[test]
    fn a_new_set_has_a_ca_and_one_verified_certificate_per_identity() {
        let s = CertSettings {
            router_names: vec!["10.77.0.1".into(), "router.clinic.example".into()],
            ..CertSettings::default()
        };
        let set = issue(&s, None, TODAY).expect("issued");
        let ca_pem = parse(&set.new_ca.as_ref().expect("new CA").certificate_pem);
        let ca = ca_pem.parse_x509().expect("CA");
        assert!(ca.is_ca());
        assert_eq!(common_name(&ca_pem), "aorta clinic CA");
        assert_eq!(set.certificates.len(), DEFAULT_IDENTITIES.len());
        for (issued, id) in set.certificates.iter().zip(DEFAULT_IDENTITIES) {
            let pem = parse(&issued.certificate_pem);
            assert_eq!(common_name(&pem), id);
            let cert = pem.parse_x509().expect("leaf");
            assert!(!cert.is_ca());
            cert.verify_signature(Some(ca.public_key())).expect("signed by the CA");
            assert_eq!(cert.validity().not_before.to_datetime().date().to_string(), "2026-12-12");
            assert_eq!(cert.validity().not_after.to_datetime().date().to_string(), "2029-03-16");
            let eku = cert.extended_key_usage().expect("eku").expect("present").value;
            assert!(eku.client_auth);
            assert_eq!(eku.server_auth, id == "router", "{id}");
            let sans = cert.subject_alternative_name().expect("san").map(|e| e.value.general_names.len());
            assert_eq!(sans, (id == "router").then_some(2), "{id}");
            assert!(issued.private_key_pem.starts_with("-----BEGIN PRIVATE KEY-----"));
        }
    }

    #[test]
    fn an_existing_ca_issues_more_and_a_foreign_key_is_refused() {
        let first = issue(&CertSettings::default(), None, TODAY).expect("first");
        let ca = first.new_ca.expect("CA");
        let existing = ExistingCa { certificate_pem: ca.certificate_pem.clone(), private_key_pem: ca.private_key_pem };
        let more = CertSettings { identities: vec!["robot-2".into()], ..CertSettings::default() };
        let set = issue(&more, Some(&existing), TODAY).expect("second");
        assert!(set.new_ca.is_none());
        let ca_cert = parse(&ca.certificate_pem);
        let leaf = parse(&set.certificates[0].certificate_pem);
        leaf.parse_x509()
            .expect("leaf")
            .verify_signature(Some(ca_cert.parse_x509().expect("ca").public_key()))
            .expect("same CA");

        let other = issue(&CertSettings::default(), None, TODAY).expect("other").new_ca.expect("CA");
        let mixed = ExistingCa { certificate_pem: ca.certificate_pem, private_key_pem: other.private_key_pem };
        let err = issue(&more, Some(&mixed), TODAY).expect_err("foreign key");
        assert!(err.to_string().contains("does not belong"), "{err}");
        let leaf_as_ca = ExistingCa {
            certificate_pem: first.certificates[0].certificate_pem.clone(),
            private_key_pem: first.certificates[0].private_key_pem.clone(),
        };
        let err = issue(&more, Some(&leaf_as_ca), TODAY).expect_err("not a CA");
        assert!(err.to_string().contains("not a CA"), "{err}");
    }

    #[test]
    fn bad_names_and_validity_are_named() {
        let bad = |f: fn(&mut CertSettings)| {
            let mut s = CertSettings::default();
            f(&mut s);
            issue(&s, None, TODAY).expect_err("refused").to_string()
        };
        assert!(bad(|s| s.identities = vec!["Robot PC".into()]).contains("\"Robot PC\""));
        assert!(bad(|s| s.identities = vec!["../robot".into()]).contains("../robot"));
        assert!(bad(|s| s.identities = vec!["mpc".into(), "mpc".into()]).contains("twice"));
        assert!(bad(|s| s.router_names = vec!["router_1.local".into()]).contains("router_1.local"));
        assert!(bad(|s| s.validity_days = 0).contains("validity of 0 days"));
    }
}

//! Authentication: station and operator bearer tokens. Tokens come from the config file
//! (`token`, or its SHA-256 as `token_sha256`) or from an environment variable named by
//! `token_env`; only their SHA-256 is kept, and a presented token is compared against
//! every configured hash in constant time. A station token is bound to the radars it may
//! send for (and, with `references = true`, to GPS/ADS-B references); an operator token
//! allows the actions that change state and, with `auth.operator_reads`, the reads.

use sha2::{Digest, Sha256};

use crate::domain::RadarIdx;
use subtle::ConstantTimeEq;

/// A token's SHA-256.
#[derive(Clone, PartialEq, Eq)]
pub(crate) struct TokenHash([u8; 32]);

impl std::fmt::Debug for TokenHash {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TokenHash(..)")
    }
}

impl TokenHash {
    pub(crate) fn of(token: &str) -> TokenHash {
        TokenHash(Sha256::digest(token.as_bytes()).into())
    }

    /// From 64 hex digits.
    pub(crate) fn from_hex(hex_digits: &str) -> Option<TokenHash> {
        let mut out = [0u8; 32];
        hex::decode_to_slice(hex_digits.trim(), &mut out).ok()?;
        Some(TokenHash(out))
    }
}

/// A station: which radars it may send plots for.
#[derive(Debug, Clone)]
pub(crate) struct Station {
    pub(crate) name: String,
    pub(crate) hash: TokenHash,
    /// Radar indices.
    pub(crate) radars: Vec<RadarIdx>,
    pub(crate) references: bool,
}

#[derive(Debug, Clone)]
pub(crate) struct Operator {
    pub(crate) name: String,
    pub(crate) hash: TokenHash,
}

/// Who presented a token.
#[derive(Debug, Clone)]
pub(crate) enum Principal {
    Station(Station),
    Operator(Operator),
}

impl Principal {
    pub(crate) fn name(&self) -> &str {
        match self {
            Principal::Station(s) => &s.name,
            Principal::Operator(o) => &o.name,
        }
    }

    pub(crate) fn may_send_for(&self, radar: RadarIdx) -> bool {
        matches!(self, Principal::Station(s) if s.radars.contains(&radar))
    }

    pub(crate) fn may_send_references(&self) -> bool {
        match self {
            Principal::Station(s) => s.references,
            Principal::Operator(_) => true,
        }
    }

    pub(crate) fn is_operator(&self) -> bool {
        matches!(self, Principal::Operator(_))
    }
}

/// The configured tokens.
#[derive(Debug, Clone, Default)]
pub struct AuthConfig {
    pub(crate) stations: Vec<Station>,
    pub(crate) operators: Vec<Operator>,
    /// Reads (GET) need an operator token too.
    pub(crate) operator_reads: bool,
}

impl AuthConfig {
    /// Whether any token is configured: then every plot and every state change needs one.
    pub fn enabled(&self) -> bool {
        !self.stations.is_empty() || !self.operators.is_empty()
    }

    /// The principal a token belongs to. Every hash is compared, in constant time, so the
    /// answer's timing does not depend on which one matched or how much of it.
    pub(crate) fn identify(&self, token: &str) -> Option<Principal> {
        let presented = TokenHash::of(token);
        let mut found = None;
        for s in &self.stations {
            if bool::from(s.hash.0.ct_eq(&presented.0)) {
                found = Some(Principal::Station(s.clone()));
            }
        }
        for o in &self.operators {
            if bool::from(o.hash.0.ct_eq(&presented.0)) {
                found = Some(Principal::Operator(o.clone()));
            }
        }
        found
    }
}

/// The token of an `Authorization: Bearer …` header value.
pub(crate) fn bearer(header: &str) -> Option<&str> {
    let (scheme, token) = header.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> AuthConfig {
        AuthConfig {
            stations: vec![Station {
                name: "b-station".into(),
                hash: TokenHash::of("s3cret-b"),
                radars: vec![RadarIdx(1)],
                references: false,
            }],
            operators: vec![Operator {
                name: "ops".into(),
                hash: TokenHash::from_hex(
                    "2bb80d537b1da3e38bd30361aa855686bde0eacd7162fef6a25fe97bf527a25b",
                )
                .unwrap(),
            }],
            operator_reads: false,
        }
    }

    #[test]
    fn tokens_identify_their_principal_only() {
        let a = config();
        let s = a.identify("s3cret-b").unwrap();
        assert!(s.may_send_for(RadarIdx(1)) && !s.may_send_for(RadarIdx(0)) && !s.is_operator());
        assert!(!s.may_send_references());
        // SHA-256("secret").
        assert!(a.identify("secret").unwrap().is_operator());
        assert!(a.identify("s3cret-c").is_none());
        assert!(a.identify("").is_none());
    }

    #[test]
    fn hashes_never_print() {
        assert_eq!(format!("{:?}", TokenHash::of("x")), "TokenHash(..)");
    }

    #[test]
    fn bearer_header() {
        assert_eq!(bearer("Bearer abc"), Some("abc"));
        assert_eq!(bearer("bearer  abc "), Some("abc"));
        assert_eq!(bearer("Basic abc"), None);
        assert_eq!(bearer("Bearer"), None);
    }
}

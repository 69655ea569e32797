//! Optional bearer-token authentication: `authorization: Bearer <token>` compared in constant
//! time against every accepted token, on every gRPC method (health excepted) and REST route
//! (`/healthz`, `/readyz` excepted, `/metrics` unless configured). A refusal never says which
//! part was wrong.

/// Equal in time that depends only on the lengths, not on where the bytes differ.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = (a.len() ^ b.len()) as u64;
    let n = a.len().max(b.len());
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= u64::from(x ^ y);
    }
    diff == 0
}

/// Whether an `authorization` header value carries one of `tokens` (every token is compared,
/// so the time does not tell which one matched). No tokens: everything passes.
pub fn authorized(tokens: &[String], header: Option<&str>) -> bool {
    if tokens.is_empty() {
        return true;
    }
    let Some(given) = header.and_then(|h| h.strip_prefix("Bearer ")) else {
        return false;
    };
    let mut ok = false;
    for t in tokens {
        ok |= constant_time_eq(t.as_bytes(), given.trim().as_bytes());
    }
    ok
}

/// The message of every refusal.
pub const REFUSAL: &str = "missing or invalid credentials";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_checked_whole() {
        let t = vec![
            "0123456789abcdef".to_string(),
            "fedcba9876543210".to_string(),
        ];
        assert!(authorized(&t, Some("Bearer fedcba9876543210")));
        assert!(!authorized(&t, Some("Bearer fedcba987654321")));
        assert!(!authorized(&t, Some("Bearer fedcba98765432100")));
        assert!(!authorized(&t, Some("fedcba9876543210")));
        assert!(!authorized(&t, None));
        assert!(authorized(&[], None));
        assert!(constant_time_eq(b"", b""));
        assert!(!constant_time_eq(b"a", b""));
    }
}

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

/// Whether the request's `authorization` header values carry one of `tokens` (every token is
/// compared, so the time does not tell which one matched). Exactly one header is accepted (a
/// second one, right or wrong, is refused: proxies and servers disagree on which of several
/// counts); the scheme `Bearer` is case-insensitive (RFC 7235). No tokens: everything passes.
pub fn authorized<'a>(tokens: &[String], mut headers: impl Iterator<Item = &'a str>) -> bool {
    if tokens.is_empty() {
        return true;
    }
    let (Some(header), None) = (headers.next(), headers.next()) else {
        return false;
    };
    let Some((scheme, given)) = header.trim_start().split_once(' ') else {
        return false;
    };
    if !scheme.eq_ignore_ascii_case("bearer") {
        return false;
    }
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
        let one = |h: &'static str| authorized(&t, std::iter::once(h));
        assert!(one("Bearer fedcba9876543210"));
        assert!(one("bearer fedcba9876543210"));
        assert!(one("BEARER 0123456789abcdef"));
        assert!(!one("Bearer fedcba987654321"));
        assert!(!one("Bearer fedcba98765432100"));
        assert!(!one("fedcba9876543210"));
        assert!(!one("Basic fedcba9876543210"));
        assert!(!authorized(&t, std::iter::empty()));
        // Right then wrong, and right twice: more than one header is refused.
        assert!(!authorized(
            &t,
            ["Bearer fedcba9876543210", "Bearer wrong-wrong-wrong"].into_iter()
        ));
        assert!(!authorized(
            &t,
            ["Bearer fedcba9876543210", "Bearer fedcba9876543210"].into_iter()
        ));
        assert!(authorized(&[], std::iter::empty()));
        assert!(constant_time_eq(b"", b""));
        assert!(!constant_time_eq(b"a", b""));
    }
}

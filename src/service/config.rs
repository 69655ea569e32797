//! Server settings: defaults, then a JSON config file (`--config`), then `HOLEPLAN_*`
//! environment variables, then command-line flags; validated once at start-up with errors that
//! name the setting.

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

/// Most worker threads `workers` may ask for.
pub const MAX_WORKERS: usize = 256;

/// Every setting of `holeplan serve`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// gRPC listen address (default 127.0.0.1:50051; containers set 0.0.0.0).
    pub grpc_addr: String,
    /// HTTP listen address (default 127.0.0.1:8080).
    pub http_addr: String,
    /// Worker threads (0: one per core).
    pub workers: usize,
    /// Jobs that may wait for a worker; beyond, RESOURCE_EXHAUSTED.
    pub queue_capacity: usize,
    /// Largest gRPC message, bytes (default 64 MiB: a 1280x960 cloud is 14.7 MB).
    pub max_message_bytes: usize,
    /// Largest cloud or depth image, points.
    pub max_points: usize,
    /// Concurrent HTTP/2 streams per connection.
    pub max_concurrent_streams: u32,
    /// How long running jobs may take to finish after SIGTERM, seconds.
    pub drain_timeout_s: f64,
    /// `text` or `json`.
    pub log_format: String,
    /// Jobs kept for `/v1/jobs/recent` (summaries and pictures, never clouds).
    pub recent_jobs: usize,
    /// Robot models kept in the cache.
    pub model_cache: usize,
    /// Largest URDF accepted by RegisterRobot or inline, bytes.
    pub max_urdf_bytes: usize,
    /// A streamed plan whose reader takes no event for this long is cancelled, seconds.
    pub slow_reader_timeout_s: f64,
    /// Events a streamed plan buffers for a reader that is behind (then the worker waits up to
    /// `slow_reader_timeout_s`).
    pub stream_buffer_events: usize,
    /// Accept RegisterRobot and inline URDFs (the only inputs that make the server keep state).
    pub register_robot: bool,
    /// File of bearer tokens, one per line (`#` comments); with `HOLEPLAN_AUTH_TOKENS`
    /// (comma-separated) they are the accepted tokens. None at all: no authentication.
    pub auth_tokens_file: Option<String>,
    /// Whether `/metrics` needs a token too (health checks never do).
    pub metrics_require_auth: bool,
    /// Server certificate chain (PEM). With `tls_key`, both listeners speak TLS only;
    /// without, plaintext (the default, for loopback use).
    pub tls_cert: Option<String>,
    /// Private key of `tls_cert` (PEM: PKCS#8, PKCS#1 or SEC1).
    pub tls_key: Option<String>,
    /// CA bundle (PEM) for client certificates: when set, every connection (health checks too)
    /// must present a certificate it signed (mutual TLS).
    pub tls_client_ca: Option<String>,
    /// Most bytes a `binary_compressed` PCD may decode to (up to its last x y z block) per
    /// request; a body declaring more is refused before anything is allocated.
    pub max_decoded_bytes: usize,
    /// Bytes that the request bodies being received may hold together, over every connection
    /// and stream (see [`crate::service::budget`]); a body that would pass it fails.
    pub max_inflight_body_bytes: usize,
    /// Open connections per listener; above it a connection is closed at once (the HTTP
    /// listener keeps `/healthz` and `/readyz` answering on a small reserve beyond the cap).
    pub max_connections: usize,
    /// A connection with no request in flight for this long is closed, seconds (both
    /// listeners; also a connection that never sends a request).
    pub idle_timeout_s: f64,
    /// A response (a gRPC stream's event, an HTTP body) its client does not take for this long
    /// closes the connection, seconds.
    pub unread_timeout_s: f64,
    /// An HTTP request's header must arrive within this, seconds.
    pub header_read_timeout_s: f64,
    /// An HTTP request (body read, job and answer) or a gRPC call must end within this,
    /// seconds (a gRPC deadline shorter than it wins).
    pub request_timeout_s: f64,
    /// HTTP/2 keepalive: the server pings a connection this often, seconds, and closes it when
    /// a ping is not answered within `http2_keepalive_timeout_s`.
    pub http2_keepalive_interval_s: f64,
    pub http2_keepalive_timeout_s: f64,
    /// A gRPC connection is asked to go away (GOAWAY) after this long, seconds, and closed
    /// `max_connection_age_grace_s` later whatever it is doing (a stream its client never reads
    /// ends there).
    pub max_connection_age_s: f64,
    pub max_connection_age_grace_s: f64,
    /// The accepted tokens, read at start-up (never from the config file itself).
    #[serde(skip)]
    pub auth_tokens: Vec<String>,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            grpc_addr: "127.0.0.1:50051".into(),
            http_addr: "127.0.0.1:8080".into(),
            workers: 0,
            queue_capacity: 16,
            max_message_bytes: 64 << 20,
            max_points: 4_000_000,
            max_concurrent_streams: 64,
            drain_timeout_s: 20.0,
            log_format: "text".into(),
            recent_jobs: 32,
            model_cache: 8,
            max_urdf_bytes: 4 << 20,
            slow_reader_timeout_s: 10.0,
            stream_buffer_events: 8,
            register_robot: true,
            auth_tokens_file: None,
            metrics_require_auth: false,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            max_decoded_bytes: 64 << 20,
            max_inflight_body_bytes: 128 << 20,
            max_connections: 1024,
            idle_timeout_s: 60.0,
            header_read_timeout_s: 10.0,
            unread_timeout_s: 30.0,
            request_timeout_s: 30.0,
            http2_keepalive_interval_s: 30.0,
            http2_keepalive_timeout_s: 10.0,
            max_connection_age_s: 3600.0,
            max_connection_age_grace_s: 60.0,
            auth_tokens: Vec::new(),
        }
    }
}

fn parse_bool(name: &str, v: &str) -> Result<bool, String> {
    match v.trim() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "0" | "false" | "no" | "off" => Ok(false),
        _ => Err(format!("{name}={v:?} is not true or false")),
    }
}

impl ServeConfig {
    /// Reads the config file (JSON with any of the fields) over the defaults.
    ///
    /// # Errors
    /// An unreadable file or a malformed or unknown field.
    pub fn from_file(path: &std::path::Path) -> Result<Self, String> {
        let text =
            std::fs::read_to_string(path).map_err(|e| format!("config {}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("config {}: {e}", path.display()))
    }

    /// Applies `HOLEPLAN_GRPC_ADDR`, `HOLEPLAN_HTTP_ADDR`, `HOLEPLAN_WORKERS`,
    /// `HOLEPLAN_QUEUE_CAPACITY`, `HOLEPLAN_MAX_MESSAGE_BYTES`, `HOLEPLAN_MAX_POINTS`,
    /// `HOLEPLAN_MAX_CONCURRENT_STREAMS`, `HOLEPLAN_DRAIN_TIMEOUT_S`, `HOLEPLAN_LOG_FORMAT`,
    /// `HOLEPLAN_RECENT_JOBS`, `HOLEPLAN_MODEL_CACHE`, `HOLEPLAN_MAX_URDF_BYTES`,
    /// `HOLEPLAN_SLOW_READER_TIMEOUT_S`, `HOLEPLAN_STREAM_BUFFER_EVENTS`,
    /// `HOLEPLAN_REGISTER_ROBOT`, `HOLEPLAN_METRICS_REQUIRE_AUTH`, `HOLEPLAN_AUTH_TOKENS_FILE`,
    /// `HOLEPLAN_AUTH_TOKENS` (comma-separated), `HOLEPLAN_TLS_CERT`, `HOLEPLAN_TLS_KEY`,
    /// `HOLEPLAN_TLS_CLIENT_CA`.
    ///
    /// # Errors
    /// A variable that does not parse, by name.
    pub fn apply_env(&mut self, get: impl Fn(&str) -> Option<String>) -> Result<(), String> {
        fn num<T: std::str::FromStr>(name: &str, v: &str) -> Result<T, String> {
            v.trim()
                .parse()
                .map_err(|_| format!("{name}={v:?} is not a valid number"))
        }
        if let Some(v) = get("HOLEPLAN_GRPC_ADDR") {
            self.grpc_addr = v;
        }
        if let Some(v) = get("HOLEPLAN_HTTP_ADDR") {
            self.http_addr = v;
        }
        if let Some(v) = get("HOLEPLAN_LOG_FORMAT") {
            self.log_format = v;
        }
        macro_rules! n {
            ($var:literal, $field:ident) => {
                if let Some(v) = get($var) {
                    self.$field = num($var, &v)?;
                }
            };
        }
        n!("HOLEPLAN_WORKERS", workers);
        n!("HOLEPLAN_QUEUE_CAPACITY", queue_capacity);
        n!("HOLEPLAN_MAX_MESSAGE_BYTES", max_message_bytes);
        n!("HOLEPLAN_MAX_POINTS", max_points);
        n!("HOLEPLAN_MAX_CONCURRENT_STREAMS", max_concurrent_streams);
        n!("HOLEPLAN_DRAIN_TIMEOUT_S", drain_timeout_s);
        n!("HOLEPLAN_RECENT_JOBS", recent_jobs);
        n!("HOLEPLAN_MODEL_CACHE", model_cache);
        n!("HOLEPLAN_MAX_URDF_BYTES", max_urdf_bytes);
        n!("HOLEPLAN_SLOW_READER_TIMEOUT_S", slow_reader_timeout_s);
        n!("HOLEPLAN_STREAM_BUFFER_EVENTS", stream_buffer_events);
        n!("HOLEPLAN_MAX_DECODED_BYTES", max_decoded_bytes);
        n!("HOLEPLAN_MAX_INFLIGHT_BODY_BYTES", max_inflight_body_bytes);
        n!("HOLEPLAN_MAX_CONNECTIONS", max_connections);
        n!("HOLEPLAN_IDLE_TIMEOUT_S", idle_timeout_s);
        n!("HOLEPLAN_HEADER_READ_TIMEOUT_S", header_read_timeout_s);
        n!("HOLEPLAN_UNREAD_TIMEOUT_S", unread_timeout_s);
        n!("HOLEPLAN_REQUEST_TIMEOUT_S", request_timeout_s);
        n!(
            "HOLEPLAN_HTTP2_KEEPALIVE_INTERVAL_S",
            http2_keepalive_interval_s
        );
        n!(
            "HOLEPLAN_HTTP2_KEEPALIVE_TIMEOUT_S",
            http2_keepalive_timeout_s
        );
        n!("HOLEPLAN_MAX_CONNECTION_AGE_S", max_connection_age_s);
        n!(
            "HOLEPLAN_MAX_CONNECTION_AGE_GRACE_S",
            max_connection_age_grace_s
        );
        if let Some(v) = get("HOLEPLAN_REGISTER_ROBOT") {
            self.register_robot = parse_bool("HOLEPLAN_REGISTER_ROBOT", &v)?;
        }
        if let Some(v) = get("HOLEPLAN_METRICS_REQUIRE_AUTH") {
            self.metrics_require_auth = parse_bool("HOLEPLAN_METRICS_REQUIRE_AUTH", &v)?;
        }
        if let Some(v) = get("HOLEPLAN_AUTH_TOKENS_FILE") {
            self.auth_tokens_file = Some(v);
        }
        for (var, field) in [
            ("HOLEPLAN_TLS_CERT", &mut self.tls_cert),
            ("HOLEPLAN_TLS_KEY", &mut self.tls_key),
            ("HOLEPLAN_TLS_CLIENT_CA", &mut self.tls_client_ca),
        ] {
            if let Some(v) = get(var) {
                *field = (!v.trim().is_empty()).then_some(v);
            }
        }
        if let Some(v) = get("HOLEPLAN_AUTH_TOKENS") {
            let before = self.auth_tokens.len();
            self.auth_tokens.extend(
                v.split(',')
                    .map(str::trim)
                    .filter(|t| !t.is_empty())
                    .map(str::to_string),
            );
            // Set but empty would silently mean "no authentication": refuse instead.
            if self.auth_tokens.len() == before {
                return Err(format!(
                    "HOLEPLAN_AUTH_TOKENS is set but holds no token ({v:?}); unset it to run without authentication"
                ));
            }
        }
        Ok(())
    }

    /// Reads the tokens file, if any, into the accepted tokens.
    ///
    /// # Errors
    /// An unreadable file.
    pub fn load_tokens(&mut self) -> Result<(), String> {
        if let Some(p) = &self.auth_tokens_file {
            let text =
                std::fs::read_to_string(p).map_err(|e| format!("auth_tokens_file {p}: {e}"))?;
            let before = self.auth_tokens.len();
            self.auth_tokens.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(str::to_string),
            );
            if self.auth_tokens.len() == before {
                return Err(format!(
                    "auth_tokens_file {p} holds no token (only blank lines or comments); a configured token source must yield one"
                ));
            }
        }
        Ok(())
    }

    /// Checks every setting; returns the two addresses.
    ///
    /// # Errors
    /// The first bad setting, by name, with its value.
    pub fn validate(&self) -> Result<(SocketAddr, SocketAddr), String> {
        let addr = |name: &str, v: &str| -> Result<SocketAddr, String> {
            v.parse()
                .map_err(|_| format!("{name} {v:?} is not an address like 127.0.0.1:50051"))
        };
        let g = addr("grpc_addr", &self.grpc_addr)?;
        let h = addr("http_addr", &self.http_addr)?;
        if g == h && g.port() != 0 {
            return Err(format!("grpc_addr and http_addr are both {g}"));
        }
        let count = |name: &str, v: usize, lo: usize, hi: usize| -> Result<(), String> {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} {v} must be between {lo} and {hi}"))
            }
        };
        count("workers", self.workers, 0, MAX_WORKERS)?;
        count("queue_capacity", self.queue_capacity, 0, 4096)?;
        count("max_message_bytes", self.max_message_bytes, 1024, 1 << 30)?;
        count("max_points", self.max_points, 1, 50_000_000)?;
        count("max_decoded_bytes", self.max_decoded_bytes, 1024, 1 << 32)?;
        count(
            "max_inflight_body_bytes",
            self.max_inflight_body_bytes,
            1024,
            1 << 34,
        )?;
        count(
            "max_concurrent_streams",
            self.max_concurrent_streams as usize,
            1,
            10_000,
        )?;
        count("max_connections", self.max_connections, 1, 100_000)?;
        count("recent_jobs", self.recent_jobs, 0, 10_000)?;
        count("model_cache", self.model_cache, 1, 1024)?;
        count("max_urdf_bytes", self.max_urdf_bytes, 1024, 1 << 30)?;
        count("stream_buffer_events", self.stream_buffer_events, 1, 4096)?;
        let secs = |name: &str, v: f64, lo: f64, hi: f64| -> Result<(), String> {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(format!("{name} {v} must be between {lo} and {hi} seconds"))
            }
        };
        secs("drain_timeout_s", self.drain_timeout_s, 0.0, 3600.0)?;
        secs(
            "slow_reader_timeout_s",
            self.slow_reader_timeout_s,
            0.01,
            3600.0,
        )?;
        secs("idle_timeout_s", self.idle_timeout_s, 0.1, 86_400.0)?;
        secs(
            "header_read_timeout_s",
            self.header_read_timeout_s,
            0.1,
            3600.0,
        )?;
        secs("unread_timeout_s", self.unread_timeout_s, 0.1, 3600.0)?;
        secs("request_timeout_s", self.request_timeout_s, 0.1, 3600.0)?;
        secs(
            "http2_keepalive_interval_s",
            self.http2_keepalive_interval_s,
            1.0,
            86_400.0,
        )?;
        secs(
            "http2_keepalive_timeout_s",
            self.http2_keepalive_timeout_s,
            0.1,
            3600.0,
        )?;
        secs(
            "max_connection_age_s",
            self.max_connection_age_s,
            1.0,
            604_800.0,
        )?;
        secs(
            "max_connection_age_grace_s",
            self.max_connection_age_grace_s,
            0.0,
            3600.0,
        )?;
        if self.log_format != "text" && self.log_format != "json" {
            return Err(format!(
                "log_format {:?} must be text or json",
                self.log_format
            ));
        }
        if self.auth_tokens.iter().any(|t| t.len() < 16) {
            return Err("auth tokens must be at least 16 characters".into());
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => return Err("tls_cert is set but tls_key is not".into()),
            (None, Some(_)) => return Err("tls_key is set but tls_cert is not".into()),
            _ => {}
        }
        if self.tls_client_ca.is_some() && self.tls_cert.is_none() {
            return Err("tls_client_ca needs tls_cert and tls_key (mutual TLS is TLS)".into());
        }
        Ok((g, h))
    }

    /// Workers to start.
    pub fn worker_count(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism().map_or(2, |n| n.get())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_overrides_and_validation_name_the_setting() {
        let mut c = ServeConfig::default();
        let env = |k: &str| match k {
            "HOLEPLAN_GRPC_ADDR" => Some("0.0.0.0:6000".to_string()),
            "HOLEPLAN_WORKERS" => Some("3".to_string()),
            _ => None,
        };
        c.apply_env(env).unwrap();
        assert_eq!(c.workers, 3);
        assert!(c.validate().is_ok());
        let e = c
            .apply_env(|k| (k == "HOLEPLAN_QUEUE_CAPACITY").then(|| "many".to_string()))
            .unwrap_err();
        assert!(e.contains("HOLEPLAN_QUEUE_CAPACITY"), "{e}");
        c.http_addr = "nowhere".into();
        assert!(c.validate().unwrap_err().contains("http_addr"));
        let bad: Result<ServeConfig, _> = serde_json::from_str(r#"{"wokers": 2}"#);
        assert!(bad.is_err());
        // Upper bounds: thousands of threads or a terabyte message are refused by name.
        for (json, name) in [
            (r#"{"workers": 3000}"#, "workers"),
            (
                r#"{"max_message_bytes": 1000000000000}"#,
                "max_message_bytes",
            ),
            (r#"{"idle_timeout_s": 1e308}"#, "idle_timeout_s"),
            (r#"{"max_decoded_bytes": 10}"#, "max_decoded_bytes"),
            (
                r#"{"max_inflight_body_bytes": 10}"#,
                "max_inflight_body_bytes",
            ),
        ] {
            let c: ServeConfig = serde_json::from_str(json).unwrap();
            let e = c.validate().unwrap_err();
            assert!(e.contains(name), "{json}: {e}");
        }
    }

    #[test]
    fn a_token_source_that_yields_no_token_stops_the_start() {
        for v in [",,", " ", ""] {
            let mut c = ServeConfig::default();
            let e = c
                .apply_env(|k| (k == "HOLEPLAN_AUTH_TOKENS").then(|| v.to_string()))
                .unwrap_err();
            assert!(e.contains("HOLEPLAN_AUTH_TOKENS"), "{v:?}: {e}");
        }
        let dir = std::env::temp_dir().join(format!("holeplan-tokens-{}", std::process::id()));
        std::fs::write(&dir, "\n   \n# only a comment\n").unwrap();
        let mut c = ServeConfig {
            auth_tokens_file: Some(dir.display().to_string()),
            ..Default::default()
        };
        let e = c.load_tokens().unwrap_err();
        assert!(e.contains("auth_tokens_file"), "{e}");
        std::fs::write(&dir, "# a comment\n0123456789abcdef\n").unwrap();
        let mut c = ServeConfig {
            auth_tokens_file: Some(dir.display().to_string()),
            ..Default::default()
        };
        c.load_tokens().unwrap();
        assert_eq!(c.auth_tokens, vec!["0123456789abcdef".to_string()]);
        let _ = std::fs::remove_file(&dir);
    }
}

//! Server settings: defaults, then a JSON config file (`--config`), then `HOLEPLAN_*`
//! environment variables, then command-line flags; validated once at start-up with errors that
//! name the setting.

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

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
            self.auth_tokens.extend(
                v.split(',')
                    .map(str::trim)
                    .filter(|t| !t.is_empty())
                    .map(str::to_string),
            );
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
            self.auth_tokens.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(str::to_string),
            );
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
        if self.max_message_bytes < 1024 {
            return Err(format!(
                "max_message_bytes {} is below 1024",
                self.max_message_bytes
            ));
        }
        if self.max_points == 0 {
            return Err("max_points must be at least 1".into());
        }
        if self.max_concurrent_streams == 0 {
            return Err("max_concurrent_streams must be at least 1".into());
        }
        if !(self.drain_timeout_s.is_finite() && self.drain_timeout_s >= 0.0) {
            return Err(format!(
                "drain_timeout_s {} must be zero or positive",
                self.drain_timeout_s
            ));
        }
        if !(self.slow_reader_timeout_s.is_finite() && self.slow_reader_timeout_s > 0.0) {
            return Err(format!(
                "slow_reader_timeout_s {} must be positive",
                self.slow_reader_timeout_s
            ));
        }
        if self.log_format != "text" && self.log_format != "json" {
            return Err(format!(
                "log_format {:?} must be text or json",
                self.log_format
            ));
        }
        if self.auth_tokens.iter().any(|t| t.len() < 16) {
            return Err("auth tokens must be at least 16 characters".into());
        }
        if self.stream_buffer_events == 0 {
            return Err("stream_buffer_events must be at least 1".into());
        }
        if self.model_cache == 0 {
            return Err("model_cache must be at least 1".into());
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
    }
}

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

/// A setting that cannot be used, by name and source, with what was given.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("config {path}: {message}")]
    File { path: String, message: String },
    /// An environment variable or a `--set` flag that does not parse as its setting's type.
    #[error("{source_name}={value:?} {expected}")]
    Unparsable {
        source_name: String,
        value: String,
        expected: &'static str,
    },
    #[error("--set {0:?}: not a setting (settings: {1})")]
    UnknownSetting(String, String),
    #[error("--set {0:?}: write NAME=VALUE")]
    NotAnAssignment(String),
    #[error("{name} {value:?} is not an address like 127.0.0.1:50051")]
    Address { name: &'static str, value: String },
    #[error("grpc_addr and http_addr are both {0}")]
    SameAddress(SocketAddr),
    #[error("{name} {value} must be between {min} and {max}{unit}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    },
    #[error("log_format {0:?} must be text or json")]
    LogFormat(String),
    #[error("{0}")]
    Tokens(String),
    #[error("{0}")]
    Tls(&'static str),
}

/// The numeric settings' ranges: (name, least, most, unit). Counts and sizes first, then
/// seconds.
const RANGES: &[(&str, f64, f64, &str)] = &[
    ("workers", 0.0, MAX_WORKERS as f64, ""),
    ("queue_capacity", 0.0, 4096.0, ""),
    ("max_message_bytes", 1024.0, (1u64 << 30) as f64, ""),
    ("max_points", 1.0, 50_000_000.0, ""),
    ("max_decoded_bytes", 1024.0, (1u64 << 32) as f64, ""),
    ("max_inflight_body_bytes", 1024.0, (1u64 << 34) as f64, ""),
    ("max_concurrent_streams", 1.0, 10_000.0, ""),
    ("max_connections", 1.0, 100_000.0, ""),
    ("recent_jobs", 0.0, 10_000.0, ""),
    ("model_cache", 1.0, 1024.0, ""),
    ("max_urdf_bytes", 1024.0, (1u64 << 30) as f64, ""),
    ("stream_buffer_events", 1.0, 4096.0, ""),
    ("drain_timeout_s", 0.0, 3600.0, " seconds"),
    ("slow_reader_timeout_s", 0.01, 3600.0, " seconds"),
    ("idle_timeout_s", 0.1, 86_400.0, " seconds"),
    ("header_read_timeout_s", 0.1, 3600.0, " seconds"),
    ("unread_timeout_s", 0.1, 3600.0, " seconds"),
    ("request_timeout_s", 0.1, 3600.0, " seconds"),
    ("http2_keepalive_interval_s", 1.0, 86_400.0, " seconds"),
    ("http2_keepalive_timeout_s", 0.1, 3600.0, " seconds"),
    ("max_connection_age_s", 1.0, 604_800.0, " seconds"),
    ("max_connection_age_grace_s", 0.0, 3600.0, " seconds"),
];

/// The settings that may be absent (paths): an empty text unsets them.
const OPTIONAL: &[&str] = &["auth_tokens_file", "tls_cert", "tls_key", "tls_client_ca"];

/// The environment variable of a setting: `HOLEPLAN_` and its name in capitals.
pub fn env_var(setting: &str) -> String {
    format!("HOLEPLAN_{}", setting.to_ascii_uppercase())
}

impl ServeConfig {
    /// Reads the config file (JSON with any of the fields) over the defaults.
    ///
    /// # Errors
    /// An unreadable file or a malformed or unknown field.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let file = |message: String| ConfigError::File {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| file(e.to_string()))
    }

    /// The settings' names, as the config file, `--set` and the environment (upper-cased,
    /// after `HOLEPLAN_`) spell them: every field of [`ServeConfig`] but the tokens read at
    /// start-up.
    pub fn setting_names() -> Vec<String> {
        match serde_json::to_value(ServeConfig::default()) {
            Ok(serde_json::Value::Object(m)) => m.keys().cloned().collect(),
            _ => Vec::new(),
        }
    }

    /// Sets one setting from its text, as the environment or a flag gives it: numbers and
    /// booleans (`1`/`0`, `true`/`false`, `yes`/`no`, `on`/`off`) parsed to the setting's
    /// type, text as it is; for a path setting an empty text unsets it. `source_name` is what
    /// an error names (the variable or the flag).
    ///
    /// # Errors
    /// An unknown setting, or a text that is not of the setting's type.
    pub fn set(&mut self, name: &str, text: &str, source_name: &str) -> Result<(), ConfigError> {
        use serde_json::Value;
        let mut all = match serde_json::to_value(&*self) {
            Ok(Value::Object(m)) => m,
            _ => serde_json::Map::new(),
        };
        let unparsable = |expected| ConfigError::Unparsable {
            source_name: source_name.to_string(),
            value: text.to_string(),
            expected,
        };
        let Some(current) = all.get(name) else {
            return Err(ConfigError::UnknownSetting(
                name.into(),
                ServeConfig::setting_names().join(", "),
            ));
        };
        let value = if OPTIONAL.contains(&name) {
            // The optional settings are paths: empty unsets.
            if text.trim().is_empty() {
                Value::Null
            } else {
                Value::String(text.to_string())
            }
        } else {
            match current {
                Value::Bool(_) => match text.trim() {
                    "1" | "true" | "yes" | "on" => Value::Bool(true),
                    "0" | "false" | "no" | "off" => Value::Bool(false),
                    _ => return Err(unparsable("is not true or false")),
                },
                Value::Number(_) => Value::Number(
                    text.trim()
                        .parse()
                        .map_err(|_| unparsable("is not a valid number"))?,
                ),
                _ => Value::String(text.to_string()),
            }
        };
        all.insert(name.to_string(), value);
        let tokens = std::mem::take(&mut self.auth_tokens);
        let mut next: ServeConfig = serde_json::from_value(Value::Object(all))
            .map_err(|_| unparsable("is not a valid number"))?;
        next.auth_tokens = tokens;
        *self = next;
        Ok(())
    }

    /// Applies the environment: every setting's `HOLEPLAN_<NAME>` ([`env_var`]), and
    /// `HOLEPLAN_AUTH_TOKENS` (comma-separated tokens).
    ///
    /// # Errors
    /// A variable that does not parse, by name.
    pub fn apply_env(&mut self, get: impl Fn(&str) -> Option<String>) -> Result<(), ConfigError> {
        for name in ServeConfig::setting_names() {
            let var = env_var(&name);
            if let Some(v) = get(&var) {
                self.set(&name, &v, &var)?;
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
                return Err(ConfigError::Tokens(format!(
                    "HOLEPLAN_AUTH_TOKENS is set but holds no token ({v:?}); unset it to run without authentication"
                )));
            }
        }
        Ok(())
    }

    /// Applies `NAME=VALUE` assignments (the `--set` flags), in order.
    ///
    /// # Errors
    /// One that is not an assignment, names no setting, or does not parse.
    pub fn apply_assignments(&mut self, assignments: &[String]) -> Result<(), ConfigError> {
        for a in assignments {
            let Some((name, value)) = a.split_once('=') else {
                return Err(ConfigError::NotAnAssignment(a.clone()));
            };
            self.set(name.trim(), value, &format!("--set {}", name.trim()))?;
        }
        Ok(())
    }

    /// Reads the tokens file, if any, into the accepted tokens.
    ///
    /// # Errors
    /// An unreadable file.
    pub fn load_tokens(&mut self) -> Result<(), ConfigError> {
        if let Some(p) = &self.auth_tokens_file {
            let text = std::fs::read_to_string(p)
                .map_err(|e| ConfigError::Tokens(format!("auth_tokens_file {p}: {e}")))?;
            let before = self.auth_tokens.len();
            self.auth_tokens.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(str::to_string),
            );
            if self.auth_tokens.len() == before {
                return Err(ConfigError::Tokens(format!(
                    "auth_tokens_file {p} holds no token (only blank lines or comments); a configured token source must yield one"
                )));
            }
        }
        Ok(())
    }

    /// Checks every setting; returns the two addresses.
    ///
    /// # Errors
    /// The first bad setting, by name, with its value.
    pub fn validate(&self) -> Result<(SocketAddr, SocketAddr), ConfigError> {
        let addr = |name: &'static str, v: &str| -> Result<SocketAddr, ConfigError> {
            v.parse().map_err(|_| ConfigError::Address {
                name,
                value: v.to_string(),
            })
        };
        let g = addr("grpc_addr", &self.grpc_addr)?;
        let h = addr("http_addr", &self.http_addr)?;
        if g == h && g.port() != 0 {
            return Err(ConfigError::SameAddress(g));
        }
        let values = serde_json::to_value(self).unwrap_or_default();
        for &(name, min, max, unit) in RANGES {
            let value = values
                .get(name)
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN);
            if !(value.is_finite() && value >= min && value <= max) {
                return Err(ConfigError::OutOfRange {
                    name,
                    value,
                    min,
                    max,
                    unit,
                });
            }
        }
        if self.log_format != "text" && self.log_format != "json" {
            return Err(ConfigError::LogFormat(self.log_format.clone()));
        }
        if self.auth_tokens.iter().any(|t| t.len() < 16) {
            return Err(ConfigError::Tokens(
                "auth tokens must be at least 16 characters".into(),
            ));
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => return Err(ConfigError::Tls("tls_cert is set but tls_key is not")),
            (None, Some(_)) => return Err(ConfigError::Tls("tls_key is set but tls_cert is not")),
            _ => {}
        }
        if self.tls_client_ca.is_some() && self.tls_cert.is_none() {
            return Err(ConfigError::Tls(
                "tls_client_ca needs tls_cert and tls_key (mutual TLS is TLS)",
            ));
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
        assert!(e.to_string().contains("HOLEPLAN_QUEUE_CAPACITY"), "{e}");
        c.http_addr = "nowhere".into();
        assert!(c.validate().unwrap_err().to_string().contains("http_addr"));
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
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(name), "{json}: {e}");
        }
    }

    #[test]
    fn every_setting_is_set_alike_from_the_environment_and_from_set_flags() {
        let names = ServeConfig::setting_names();
        assert!(names.len() >= 30, "{names:?}");
        assert!(!names.contains(&"auth_tokens".to_string()));
        // One variable per setting, spelled from its name.
        let mut c = ServeConfig::default();
        c.apply_env(|k| match k {
            "HOLEPLAN_MAX_CONNECTION_AGE_GRACE_S" => Some("7.5".into()),
            "HOLEPLAN_REGISTER_ROBOT" => Some("off".into()),
            "HOLEPLAN_TLS_CERT" => Some("cert.pem".into()),
            "HOLEPLAN_MAX_CONCURRENT_STREAMS" => Some(" 12 ".into()),
            _ => None,
        })
        .unwrap();
        assert_eq!(c.max_connection_age_grace_s, 7.5);
        assert!(!c.register_robot);
        assert_eq!(c.tls_cert.as_deref(), Some("cert.pem"));
        assert_eq!(c.max_concurrent_streams, 12);
        // `--set` after it: a later value wins, an empty path unsets.
        c.apply_assignments(&[
            "tls_cert=".into(),
            "workers=5".into(),
            "log_format=json".into(),
        ])
        .unwrap();
        assert_eq!(c.tls_cert, None);
        assert_eq!((c.workers, c.log_format.as_str()), (5, "json"));
        // Each error names what was given and where.
        for (a, needle) in [
            ("wokers=2", "not a setting"),
            ("workers", "NAME=VALUE"),
            ("workers=-1", "--set workers=\"-1\" is not a valid number"),
            ("workers=2.5", "--set workers=\"2.5\" is not a valid number"),
            ("register_robot=maybe", "is not true or false"),
        ] {
            let e = c.apply_assignments(&[a.into()]).unwrap_err().to_string();
            assert!(e.contains(needle), "{a}: {e}");
        }
        // A failed assignment leaves the settings as they were.
        assert_eq!(c.workers, 5);
    }

    #[test]
    fn a_token_source_that_yields_no_token_stops_the_start() {
        for v in [",,", " ", ""] {
            let mut c = ServeConfig::default();
            let e = c
                .apply_env(|k| (k == "HOLEPLAN_AUTH_TOKENS").then(|| v.to_string()))
                .unwrap_err()
                .to_string();
            assert!(e.contains("HOLEPLAN_AUTH_TOKENS"), "{v:?}: {e}");
        }
        let dir = std::env::temp_dir().join(format!("holeplan-tokens-{}", std::process::id()));
        std::fs::write(&dir, "\n   \n# only a comment\n").unwrap();
        let mut c = ServeConfig {
            auth_tokens_file: Some(dir.display().to_string()),
            ..Default::default()
        };
        let e = c.load_tokens().unwrap_err().to_string();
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

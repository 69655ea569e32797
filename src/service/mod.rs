//! The planning service: gRPC (tonic) and a small REST endpoint (axum) over a fixed worker
//! pool; reflection and the standard health service; graceful shutdown.
//!
//! - `config`: settings from defaults, file, environment and flags, validated at start.
//! - `pool`: the fixed worker pool with its bounded queue.
//! - `conn`: connection limits and timeouts. `budget`: the byte budget of bodies in receipt.
//! - `state`: the shared state. `job`: the life of a job, the same for every entry point.
//! - `convert`: wire messages to library types and back, with every input check.
//! - `error`: errors mapped once to status codes with details.
//! - `grpc`: the tonic service. `http`: the axum routes. `metrics`: counters and histograms.
//! - `tls`: certificates, mutual TLS, and the HTTPS accept loop.
//! - `client`: the reference client (`holeplan client`). `load`: `holeplan bench service`.

pub mod auth;
pub mod budget;
pub mod client;
pub mod config;
pub mod conn;
pub mod convert;
pub mod error;
pub mod grpc;
pub mod http;
pub mod job;
#[cfg(feature = "harness")]
pub mod load;
pub mod metrics;
pub mod pool;
pub mod state;
pub mod tls;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;

use crate::service::config::{ConfigError, ServeConfig};
use crate::service::state::AppState;

/// Generated from `proto/holeplan/v1/holeplan.proto`.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("holeplan.v1");
    /// The file descriptor set, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/holeplan_descriptor.bin"));
}

/// A running server: its bound addresses, its state, and the handle that stops it.
pub struct Running {
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    pub state: Arc<AppState>,
    /// Starts the graceful shutdown (as SIGTERM does).
    pub shutdown: CancellationToken,
    pub done: tokio::task::JoinHandle<Result<(), ServiceFailure>>,
}

/// Why the service did not start, or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServiceFailure {
    /// A setting that cannot be used, by name.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The TLS files (each error names its setting) or a TLS configuration rustls refuses.
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error("{setting} {addr}: {error}")]
    Bind {
        setting: &'static str,
        addr: SocketAddr,
        error: std::io::Error,
    },
    /// The state or a server task could not be set up, or a server failed while running.
    #[error("{0}")]
    Server(String),
    #[error("drain_timeout_s ({drain_s:.1} s) passed with {left} job(s) still running")]
    DrainTimeout { drain_s: f64, left: usize },
}

/// A listener on `addr`, the address of `setting`.
async fn bind(
    setting: &'static str,
    addr: SocketAddr,
) -> Result<tokio::net::TcpListener, ServiceFailure> {
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|error| ServiceFailure::Bind {
            setting,
            addr,
            error,
        })
}

/// Binds both listeners, loads the embedded Baxter, and serves until `shutdown` is cancelled:
/// then health turns NOT_SERVING, new requests are refused (UNAVAILABLE), running jobs finish
/// (up to the drain timeout), and the servers stop.
///
/// # Errors
/// A bad setting or an address that cannot be bound.
pub async fn start(config: ServeConfig) -> Result<Running, ServiceFailure> {
    let mut config = config;
    config.load_tokens()?;
    let (g, h) = config.validate()?;
    let tls = tls::TlsFiles::from_config(&config)?;
    let grpc_listener = bind("grpc_addr", g).await?;
    let http_listener = bind("http_addr", h).await?;
    let server = |e: &dyn std::fmt::Display| ServiceFailure::Server(e.to_string());
    let grpc_addr = grpc_listener.local_addr().map_err(|e| server(&e))?;
    let http_addr = http_listener.local_addr().map_err(|e| server(&e))?;
    let cfg = config.clone();
    let state = Arc::new(
        tokio::task::spawn_blocking(move || AppState::new(cfg))
            .await
            .map_err(|e| server(&e))?
            .map_err(|e| ServiceFailure::Server(format!("the embedded Baxter: {e}")))?,
    );
    let shutdown = CancellationToken::new();
    let stop_servers = CancellationToken::new();
    let (health, grpc) = grpc_server(
        &config,
        &state,
        grpc_listener,
        tls.as_ref(),
        stop_servers.clone(),
    )
    .await?;
    let http = http_server(
        &config,
        &state,
        http_listener,
        tls.as_ref(),
        stop_servers.clone(),
    )?;
    let servers = tokio::spawn(async move {
        let (a, ()) = tokio::join!(grpc, http);
        a.map_err(|e| ServiceFailure::Server(format!("gRPC server: {e}")))
    });
    let done = tokio::spawn(drain_and_stop(
        state.clone(),
        health,
        shutdown.clone(),
        stop_servers,
        Duration::from_secs_f64(config.drain_timeout_s),
        servers,
    ));
    tracing::info!(
        %grpc_addr,
        %http_addr,
        workers = state.pool.workers,
        tls = tls.is_some(),
        mutual_tls = tls.as_ref().is_some_and(|t| t.client_ca_pem.is_some()),
        "serving"
    );
    Ok(Running {
        grpc_addr,
        http_addr,
        state,
        shutdown,
        done,
    })
}

type Serving<T> = std::pin::Pin<Box<dyn Future<Output = T> + Send>>;

/// The gRPC server (planner, health, reflection v1 and v1alpha; bearer tokens on all but
/// health; connection limits and the body budget), serving until `stop`; with its health
/// reporter.
async fn grpc_server(
    config: &ServeConfig,
    state: &Arc<AppState>,
    listener: tokio::net::TcpListener,
    tls: Option<&tls::TlsFiles>,
    stop: CancellationToken,
) -> Result<
    (
        tonic_health::server::HealthReporter,
        Serving<Result<(), tonic::transport::Error>>,
    ),
    ServiceFailure,
> {
    let server = |e: &dyn std::fmt::Display| ServiceFailure::Server(e.to_string());
    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<proto::insertion_planner_server::InsertionPlannerServer<grpc::Service>>()
        .await;
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1().map_err(|e| server(&e))?;
    let reflection_v1alpha = reflection().build_v1alpha().map_err(|e| server(&e))?;
    let svc = proto::insertion_planner_server::InsertionPlannerServer::new(grpc::Service {
        state: state.clone(),
    })
    .max_decoding_message_size(config.max_message_bytes)
    .max_encoding_message_size(config.max_message_bytes);
    // Bearer tokens on the planner and on reflection; the health service stays open.
    let tokens = Arc::new(config.auth_tokens.clone());
    let st_auth = state.clone();
    let check = move |req: tonic::Request<()>| -> Result<tonic::Request<()>, tonic::Status> {
        let values = req.metadata().get_all("authorization");
        let h = values.iter().map(|v| v.to_str().unwrap_or(""));
        if auth::authorized(&tokens, h) {
            Ok(req)
        } else {
            st_auth.metrics.request("grpc", "Unauthenticated");
            Err(tonic::Status::unauthenticated(auth::REFUSAL))
        }
    };
    use tonic::service::interceptor::InterceptedService;
    let svc = InterceptedService::new(svc, check.clone());
    let reflection_v1 = InterceptedService::new(reflection_v1, check.clone());
    let reflection_v1alpha = InterceptedService::new(reflection_v1alpha, check);
    let secs = Duration::from_secs_f64;
    let mut builder = tonic::transport::Server::builder()
        .timeout(secs(config.request_timeout_s))
        .http2_keepalive_interval(Some(secs(config.http2_keepalive_interval_s)))
        .http2_keepalive_timeout(Some(secs(config.http2_keepalive_timeout_s)))
        .max_connection_age(secs(config.max_connection_age_s))
        .max_connection_age_grace(secs(config.max_connection_age_grace_s))
        .tcp_keepalive(Some(Duration::from_secs(60)));
    if let Some(files) = tls {
        builder = builder
            .tls_config(files.grpc_config())
            .map_err(|e| tls::TlsError::Config {
                context: "gRPC TLS",
                detail: e.to_string(),
            })?;
    }
    let rules = state.grpc_conns.clone();
    let budget = state.body_budget.clone();
    let incoming = tokio_stream::StreamExt::filter_map(
        tokio_stream::wrappers::TcpListenerStream::new(listener),
        move |accepted| {
            // No Nagle: a small response would otherwise wait for the peer's delayed ACK
            // (40 ms per call for a single client).
            let tcp = accepted.ok()?;
            let _ = tcp.set_nodelay(true);
            let (_, track) = rules.admit();
            Some(Ok::<_, std::io::Error>(conn::Tracked::new(tcp, track?)))
        },
    );
    let serving = builder
        .max_concurrent_streams(config.max_concurrent_streams)
        .layer(conn::TrackLayer)
        .layer(tower::util::MapRequestLayer::new(
            move |req: ::http::Request<tonic::body::Body>| {
                let budget = budget.clone();
                req.map(|b| tonic::body::Body::new(budget::BudgetBody::new(b, budget)))
            },
        ))
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(svc)
        .serve_with_incoming_shutdown(incoming, async move { stop.cancelled().await });
    Ok((health, Box::pin(serving)))
}

/// The REST server (behind TLS when set), with its reserve router for health checks when the
/// connection limit is reached, serving until `stop`.
fn http_server(
    config: &ServeConfig,
    state: &Arc<AppState>,
    listener: tokio::net::TcpListener,
    tls: Option<&tls::TlsFiles>,
    stop: CancellationToken,
) -> Result<Serving<()>, ServiceFailure> {
    let app = http::router(state.clone());
    let reserve_app = http::health_router(state.clone());
    let timeouts = conn::HttpTimeouts {
        header_read: Duration::from_secs_f64(config.header_read_timeout_s),
        request: Duration::from_secs_f64(config.request_timeout_s),
    };
    let rules = state.http_conns.clone();
    Ok(match tls {
        Some(files) => {
            let listener = tls::TlsListener::start(listener, files, stop.clone())?;
            Box::pin(conn::serve_http(
                listener,
                rules,
                app,
                reserve_app,
                timeouts,
                stop,
            ))
        }
        None => {
            use axum::serve::ListenerExt;
            let listener = listener.tap_io(|tcp| {
                let _ = tcp.set_nodelay(true);
            });
            Box::pin(conn::serve_http(
                listener,
                rules,
                app,
                reserve_app,
                timeouts,
                stop,
            ))
        }
    })
}

/// Waits for `shutdown`, then drains: health NOT_SERVING and new requests refused, running
/// jobs given up to `drain`, then the servers stopped and the pool closed.
async fn drain_and_stop(
    state: Arc<AppState>,
    health: tonic_health::server::HealthReporter,
    shutdown: CancellationToken,
    stop_servers: CancellationToken,
    drain: Duration,
    servers: tokio::task::JoinHandle<Result<(), ServiceFailure>>,
) -> Result<(), ServiceFailure> {
    shutdown.cancelled().await;
    tracing::info!("shutting down: draining");
    state.draining.store(true, Ordering::SeqCst);
    health
        .set_not_serving::<proto::insertion_planner_server::InsertionPlannerServer<grpc::Service>>()
        .await;
    let t = Instant::now();
    while state.pool.in_flight() > 0 && t.elapsed() < drain {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let left = state.pool.in_flight();
    if left > 0 {
        tracing::warn!(left, "drain timeout: jobs still running");
    }
    // Let the last responses leave before the servers stop.
    tokio::time::sleep(Duration::from_millis(100)).await;
    stop_servers.cancel();
    state.pool.close();
    let r = servers
        .await
        .map_err(|e| ServiceFailure::Server(e.to_string()))?;
    tracing::info!("stopped");
    r?;
    if left == 0 {
        Ok(())
    } else {
        Err(ServiceFailure::DrainTimeout {
            drain_s: drain.as_secs_f64(),
            left,
        })
    }
}

/// `holeplan serve`: starts, logs, and shuts down on SIGTERM or Ctrl-C.
///
/// # Errors
/// A start-up error, or a server that fails.
pub async fn serve(config: ServeConfig) -> Result<(), ServiceFailure> {
    let running = start(config).await?;
    eprintln!(
        "holeplan serving gRPC on {} and HTTP on {}",
        running.grpc_addr, running.http_addr
    );
    let sd = running.shutdown.clone();
    tokio::spawn(async move {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(t) => t,
                    Err(_) => {
                        let _ = ctrl_c.await;
                        sd.cancel();
                        return;
                    }
                };
            tokio::select! {
                _ = ctrl_c => {}
                _ = term.recv() => {}
            }
            sd.cancel();
            // A second SIGTERM or SIGINT while draining: stop now.
            let ctrl_c = tokio::signal::ctrl_c();
            tokio::select! {
                _ = ctrl_c => {}
                _ = term.recv() => {}
            }
            eprintln!("holeplan: second signal while draining, exiting now");
            std::process::exit(130);
        }
        #[cfg(not(unix))]
        {
            let _ = ctrl_c.await;
            sd.cancel();
        }
    });
    running
        .done
        .await
        .map_err(|e| ServiceFailure::Server(e.to_string()))?
}

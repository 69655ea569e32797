//! The state every request shares: the worker pool, the robot models and their planners, the
//! metrics, the recent jobs, the draining flag; and what jobs ask of it (a request id, a robot's
//! planner, detection as every method runs it, the check at each stage boundary).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use serde::Serialize;
use tonic::Code;

use crate::geometry::Real;
use crate::perception::detect::{Viewpoint, detect};
use crate::planning::plan::Planner;
use crate::robot::cache::ModelCache;
use crate::robot::model::RobotModel;
use crate::robot::urdf::{BAXTER_URDF, MeshSource, urdf_id};
use crate::service::config::ServeConfig;
use crate::service::convert::Limits;
use crate::service::error::{Reason, ServiceError, from_detect};
use crate::service::metrics::Metrics;
use crate::service::pool::Pool;

/// A finished job as `/v1/jobs/recent` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct JobRecord {
    pub id: String,
    pub method: &'static str,
    pub outcome: String,
    pub message: String,
    pub duration_ms: Real,
    pub holes: usize,
    pub points: usize,
    /// The detection picture (served at `/v1/jobs/{id}/overlay.svg`).
    #[serde(skip)]
    pub svg: Option<String>,
    /// The plan picture of a PlanInsertion job (`/v1/jobs/{id}/plan.svg`; kept for the newest
    /// [`PLAN_PICTURES_KEPT`] jobs only: it carries a thinned cloud).
    #[serde(skip)]
    pub plan_svg: Option<String>,
}

/// How many of the recent jobs keep their plan picture (about 100-200 kB each).
pub const PLAN_PICTURES_KEPT: usize = 16;

/// The pictures a PlanInsertion job leaves for `/v1/jobs/{id}/...`.
#[derive(Debug, Default)]
pub struct Pictures {
    pub overlay: Option<String>,
    pub plan: Option<String>,
}

/// Shared state.
pub struct AppState {
    pub config: ServeConfig,
    pub pool: Pool,
    pub models: ModelCache,
    planners: Mutex<HashMap<String, Arc<Planner>>>,
    pub baxter_id: String,
    pub draining: AtomicBool,
    pub metrics: Metrics,
    /// The connection rules and counts of each listener.
    pub grpc_conns: Arc<crate::service::conn::Listener>,
    /// Bytes of request bodies in receipt, over both servers.
    pub body_budget: Arc<crate::service::budget::ByteBudget>,
    pub http_conns: Arc<crate::service::conn::Listener>,
    pub recent: Mutex<VecDeque<JobRecord>>,
    pub started: Instant,
    next_id: AtomicU64,
    stage_hook: RwLock<Option<StageHook>>,
}

/// Called on the worker when a job starts (stage `"start"`) and at each of its stage boundaries
/// (`"queue"`, `"decode"`, `"perception"`, `"planning"`), before the cancellation and deadline
/// check. None unless set ([`AppState::set_stage_hook`], from code only): a place to trace a
/// job's stages, and how the tests slow jobs down or make one panic.
pub type StageHook = Arc<dyn Fn(&str, &JobCtx) + Send + Sync>;

/// What a job knows about its request.
#[derive(Clone)]
pub struct JobCtx {
    pub request_id: String,
    pub arrived: Instant,
    pub deadline: Option<Instant>,
    pub cancel: Arc<AtomicBool>,
}

impl JobCtx {
    /// Milliseconds since the request arrived.
    pub fn elapsed_ms(&self) -> Real {
        self.arrived.elapsed().as_secs_f64() * 1e3
    }
}

impl AppState {
    /// Loads the embedded Baxter and builds its planner, so the first request pays nothing.
    ///
    /// # Errors
    /// The embedded model failing to load (a build defect).
    pub fn new(config: ServeConfig) -> Result<Self, crate::robot::error::RobotError> {
        let models = ModelCache::new(config.model_cache);
        let baxter = models.get_or_load(BAXTER_URDF, &MeshSource::default())?;
        let baxter_id = urdf_id(BAXTER_URDF);
        let mut planners = HashMap::new();
        planners.insert(baxter_id.clone(), Arc::new(Planner::new(baxter)));
        let pool = Pool::new(config.worker_count(), config.queue_capacity);
        let rules = |name| {
            Arc::new(crate::service::conn::Listener::new(
                name,
                config.max_connections,
                std::time::Duration::from_secs_f64(config.idle_timeout_s),
                std::time::Duration::from_secs_f64(config.unread_timeout_s),
            ))
        };
        let (grpc_conns, http_conns) = (rules("grpc"), rules("http"));
        Ok(AppState {
            grpc_conns,
            body_budget: crate::service::budget::ByteBudget::new(config.max_inflight_body_bytes),
            http_conns,
            pool,
            models,
            planners: Mutex::new(planners),
            baxter_id,
            draining: AtomicBool::new(false),
            metrics: Metrics::default(),
            recent: Mutex::new(VecDeque::new()),
            started: Instant::now(),
            next_id: AtomicU64::new(1),
            stage_hook: RwLock::new(None),
            config,
        })
    }

    /// A new request id: 128 random bits in hex (not guessable from another client's id).
    pub fn request_id(&self) -> String {
        self.next_id.fetch_add(1, Ordering::Relaxed);
        let v: u128 = rand::random();
        format!("{v:032x}")
    }

    /// The client's `x-request-id` when it is usable (1-128 visible ASCII characters), else a
    /// new one.
    pub fn request_id_from(&self, given: Option<&str>) -> String {
        given
            .filter(|s| !s.is_empty() && s.len() <= 128 && s.bytes().all(|b| b.is_ascii_graphic()))
            .map_or_else(|| self.request_id(), str::to_string)
    }

    pub fn limits(&self) -> Limits {
        Limits {
            max_points: self.config.max_points,
        }
    }

    /// Records a finished job (bounded).
    pub fn record(&self, r: JobRecord) {
        if let Ok(mut q) = self.recent.lock() {
            if q.len() >= self.config.recent_jobs.max(1) {
                q.pop_front();
            }
            q.push_back(r);
            let n = q.len();
            if n > PLAN_PICTURES_KEPT
                && let Some(old) = q.get_mut(n - 1 - PLAN_PICTURES_KEPT)
            {
                old.plan_svg = None;
            }
        }
    }

    /// Sets (or with None clears) the hook every job calls at its stage boundaries.
    pub fn set_stage_hook(&self, hook: Option<StageHook>) {
        if let Ok(mut h) = self.stage_hook.write() {
            *h = hook;
        }
    }

    /// Runs the stage hook, if one is set.
    pub fn at_stage(&self, ctx: &JobCtx, stage: &str) {
        let hook = self.stage_hook.read().ok().and_then(|h| h.clone());
        if let Some(h) = hook {
            h(stage, ctx);
        }
    }

    /// Stops a job at a stage boundary when it was cancelled or its deadline passed (after the
    /// stage hook).
    ///
    /// # Errors
    /// DEADLINE_EXCEEDED or CANCELLED naming the stage.
    pub fn checkpoint(&self, ctx: &JobCtx, stage: &str) -> Result<(), ServiceError> {
        self.at_stage(ctx, stage);
        if ctx.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(ServiceError::new(
                Code::DeadlineExceeded,
                Reason::Cancelled,
                format!("{stage}: the deadline passed"),
            ));
        }
        if ctx.cancel.load(Ordering::Relaxed) {
            return Err(ServiceError::new(
                Code::Cancelled,
                Reason::Cancelled,
                format!("{stage}: cancelled (the client went away)"),
            ));
        }
        Ok(())
    }

    /// The model and planner a request names: its inline URDF (cached by hash), its robot id,
    /// or the embedded Baxter.
    ///
    /// # Errors
    /// NOT_FOUND for an unknown id, INVALID_ARGUMENT for a bad URDF.
    pub fn planner_for(
        &self,
        robot_id: &str,
        urdf: &str,
    ) -> Result<(Arc<RobotModel>, Arc<Planner>), ServiceError> {
        let id = if !urdf.is_empty() {
            self.load_urdf(urdf)?.id.clone()
        } else if robot_id.is_empty() {
            self.baxter_id.clone()
        } else {
            robot_id.to_string()
        };
        let Some(model) = self.models.get(&id) else {
            return Err(ServiceError::new(
                Code::NotFound,
                Reason::UnknownRobot,
                format!(
                    "robot id {id:?} is not known here: register it again with RegisterRobot or send the URDF inline (replicas share no state)"
                ),
            ));
        };
        if let Some(p) = self.planners.lock().ok().and_then(|m| m.get(&id).cloned()) {
            return Ok((model, p));
        }
        let p = Arc::new(Planner::new(model.clone()));
        if let Ok(mut m) = self.planners.lock() {
            if m.len() > self.config.model_cache {
                let victim = m.keys().find(|k| **k != self.baxter_id).cloned();
                if let Some(v) = victim {
                    m.remove(&v);
                }
            }
            m.insert(id, p.clone());
        }
        Ok((model, p))
    }

    /// Parses (or finds) a URDF within the size limit.
    ///
    /// # Errors
    /// INVALID_ARGUMENT naming the limit or the URDF problem.
    pub fn load_urdf(&self, urdf: &str) -> Result<Arc<RobotModel>, ServiceError> {
        if !self.config.register_robot {
            return Err(ServiceError::new(
                Code::FailedPrecondition,
                Reason::InvalidInput,
                "robot registration (RegisterRobot and inline URDFs) is turned off on this server (register_robot = false)",
            ));
        }
        if urdf.len() > self.config.max_urdf_bytes {
            return Err(ServiceError::invalid(
                "urdf",
                format!(
                    "{} bytes, over the max_urdf_bytes limit of {}",
                    urdf.len(),
                    self.config.max_urdf_bytes
                ),
            ));
        }
        self.models
            .get_or_load(urdf, &MeshSource::default())
            .map_err(|e| ServiceError::invalid("urdf", e.to_string()))
    }

    /// Detection as every method runs it (seen from the camera, the camera pose when known):
    /// errors answered as the perception stage's, its time into the stage histogram.
    pub fn perceive(
        &self,
        cloud: &crate::perception::cloud::PointCloud,
        opts: &crate::perception::detect::DetectOptions,
        base_from_camera: Option<crate::geometry::Iso3>,
    ) -> Result<crate::perception::detect::Detection, ServiceError> {
        let view = Viewpoint {
            base_from_camera,
            ..Default::default()
        };
        let det = detect(cloud, opts, &view).map_err(|e| from_detect(&e).at("perception"))?;
        self.metrics.stage("perception", det.timings_ms.total_ms);
        Ok(det)
    }
}

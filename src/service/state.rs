//! The state every request shares (worker pool, robot models and their planners, metrics,
//! recent jobs, the draining flag) and the jobs themselves: detection and the streamed plan,
//! run on a worker with their stage boundaries checked for cancellation and the deadline.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Serialize;
use tonic::Code;

use crate::geometry::Real;
use crate::perception::detect::{Viewpoint, detect};
use crate::pipeline::{PlanInput, plan};
use crate::planning::plan::Planner;
use crate::robot::cache::ModelCache;
use crate::robot::model::RobotModel;
use crate::robot::urdf::{BAXTER_URDF, MeshSource, urdf_id};
use crate::service::config::ServeConfig;
use crate::service::convert::{self, Limits};
use crate::service::error::{ServiceError, from_detect, from_plan};
use crate::service::metrics::Metrics;
use crate::service::pool::Pool;
use crate::service::proto;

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
    /// Fault injection for tests only (not settable from the command line or the
    /// environment): a pause at every stage boundary, milliseconds.
    pub test_stage_delay_ms: AtomicU64,
    /// Fault injection for tests only: the next job panics inside its worker.
    pub test_panic_next: AtomicBool,
}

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
    fn elapsed_ms(&self) -> Real {
        self.arrived.elapsed().as_secs_f64() * 1e3
    }
}

impl AppState {
    /// Loads the embedded Baxter and builds its planner, so the first request pays nothing.
    ///
    /// # Errors
    /// The embedded model failing to load (a build defect).
    pub fn new(config: ServeConfig) -> Result<Self, String> {
        let models = ModelCache::new(config.model_cache);
        let baxter = models
            .get_or_load(BAXTER_URDF, &MeshSource::default())
            .map_err(|e| format!("embedded Baxter: {e}"))?;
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
            test_stage_delay_ms: AtomicU64::new(0),
            test_panic_next: AtomicBool::new(false),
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

    /// Stops a job at a stage boundary when it was cancelled or its deadline passed; applies
    /// the test delay.
    fn checkpoint(&self, ctx: &JobCtx, stage: &str) -> Result<(), ServiceError> {
        let delay = self.test_stage_delay_ms.load(Ordering::Relaxed);
        if delay > 0 {
            let end = Instant::now() + std::time::Duration::from_millis(delay);
            while Instant::now() < end && !ctx.cancel.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
        }
        if ctx.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(ServiceError::new(
                Code::DeadlineExceeded,
                proto::FailureCode::Cancelled,
                format!("{stage}: the deadline passed"),
            ));
        }
        if ctx.cancel.load(Ordering::Relaxed) {
            return Err(ServiceError::new(
                Code::Cancelled,
                proto::FailureCode::Cancelled,
                format!("{stage}: cancelled (the client went away)"),
            ));
        }
        Ok(())
    }

    fn maybe_panic(&self) {
        if self.test_panic_next.swap(false, Ordering::SeqCst) {
            panic!("injected worker panic (test)");
        }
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
                proto::FailureCode::UnknownRobot,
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
                proto::FailureCode::InvalidInput,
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

    /// DetectHoles on a worker.
    pub fn run_detect(
        &self,
        req: &proto::DetectRequest,
        ctx: &JobCtx,
        keep_svg: bool,
    ) -> Result<(proto::DetectResponse, Option<String>), ServiceError> {
        self.maybe_panic();
        self.checkpoint(ctx, "queue")?;
        let t = Instant::now();
        let cloud = convert::sensor(req.sensor.as_ref(), self.limits())?;
        let mut opts = convert::detect_options(req.options.as_ref(), self.limits())?;
        opts.keep_outlines = keep_svg;
        let b = req
            .base_from_camera
            .as_ref()
            .map(|p| convert::pose("base_from_camera", p))
            .transpose()?;
        self.metrics
            .stage("decode", t.elapsed().as_secs_f64() * 1e3);
        self.checkpoint(ctx, "decode")?;
        let det = self.perceive(&cloud, &opts, b)?;
        let svg = keep_svg.then(|| crate::perception::svg::render(&det, Some(&cloud)));
        Ok((convert::detect_response(&det, &ctx.request_id), svg))
    }

    /// PlanInsertion on a worker; `emit` sends an event and returns false when the client is
    /// gone.
    pub fn run_plan(
        &self,
        req: &proto::PlanRequest,
        ctx: &JobCtx,
        emit: &mut dyn FnMut(proto::PlanEvent) -> bool,
        pictures: &mut Pictures,
    ) -> Result<(), ServiceError> {
        use convert::Phase;
        self.maybe_panic();
        let progress =
            |stage: &str, phase: Phase| convert::progress(stage, phase, ctx.elapsed_ms());
        let gone = || {
            ServiceError::new(
                Code::Cancelled,
                proto::FailureCode::Cancelled,
                "the client went away",
            )
        };
        if !emit(progress("queue", Phase::Finished)) {
            return Err(gone());
        }
        self.checkpoint(ctx, "queue")?;
        let Some(robot) = req.robot.as_ref() else {
            return Err(ServiceError::invalid(
                "robot",
                "missing: joint state and base_from_camera are required",
            ));
        };
        let Some(bp) = robot.base_from_camera.as_ref() else {
            return Err(ServiceError::invalid("robot.base_from_camera", "missing"));
        };
        let base_from_camera = convert::pose("robot.base_from_camera", bp)?;
        let state = convert::robot_state(robot)?;
        let opts = convert::plan_options(req.options.as_ref())?;
        let mut dopts = convert::detect_options(req.detect.as_ref(), self.limits())?;
        dopts.keep_outlines = true;
        let (_, planner) = self.planner_for(&robot.robot_id, &robot.urdf)?;
        let cloud = convert::sensor(req.sensor.as_ref(), self.limits())?;
        if !emit(progress("perception", Phase::Started)) {
            return Err(gone());
        }
        let det = self.perceive(&cloud, &dopts, Some(base_from_camera))?;
        let holes = convert::holes_event(&det);
        if !emit(progress("perception", Phase::Finished)) || !emit(holes) {
            return Err(gone());
        }
        self.checkpoint(ctx, "perception")?;
        if !emit(progress("planning", Phase::Started)) {
            return Err(gone());
        }
        let input = PlanInput {
            detection: &det,
            cloud: &cloud,
            base_from_camera,
            state: &state,
        };
        let t = Instant::now();
        let outcome = plan(&planner, &input, &opts, Some(&ctx.cancel));
        let plan_ms = t.elapsed().as_secs_f64() * 1e3;
        pictures.overlay = Some(crate::perception::svg::render(&det, Some(&cloud)));
        pictures.plan = Some(crate::pipeline::picture::render(
            &planner,
            &cloud,
            &base_from_camera,
            &det,
            (&outcome).into(),
        ));
        self.metrics.stage("planning", plan_ms);
        let outcome = match outcome {
            Ok(o) => o,
            Err(e) => {
                // A cancel inside planning: say whether it was the deadline.
                if e.code == crate::planning::plan::FailureCode::Cancelled {
                    self.checkpoint(ctx, "planning")?;
                }
                return Err(from_plan(&e));
            }
        };
        self.checkpoint(ctx, "planning")?;
        if !emit(progress("planning", Phase::Finished)) {
            return Err(gone());
        }
        if !emit(convert::trajectory_event(&outcome.plan, true)) {
            return Err(gone());
        }
        for alt in &outcome.alternatives {
            if !emit(convert::trajectory_event(alt, false)) {
                return Err(gone());
            }
        }
        let summary =
            convert::summary_event(&det, &outcome, plan_ms, ctx.elapsed_ms(), &ctx.request_id);
        if !emit(summary) {
            return Err(gone());
        }
        Ok(())
    }

    /// RegisterRobot on a worker.
    pub fn run_register(
        &self,
        req: &proto::RegisterRobotRequest,
    ) -> Result<proto::RobotInfo, ServiceError> {
        if req.urdf.is_empty() {
            return Err(ServiceError::invalid("urdf", "empty"));
        }
        let model = self.load_urdf(&req.urdf)?;
        robot_info(&model, &req.arms)
    }
}

/// The robot's description: its arms (as given, or Baxter's `left` / `right` when its links are
/// there) with their joints.
///
/// # Errors
/// INVALID_ARGUMENT when an arm's links do not form a chain, or no arm can be found.
pub fn robot_info(
    model: &RobotModel,
    arms: &[proto::ArmSpec],
) -> Result<proto::RobotInfo, ServiceError> {
    let mut out = Vec::new();
    let specs: Vec<(String, String, String)> = if arms.is_empty() {
        ["left", "right"]
            .iter()
            .filter(|a| {
                model.link(&format!("{a}_gripper")).is_some() && model.link("base").is_some()
            })
            .map(|a| (a.to_string(), "base".to_string(), format!("{a}_gripper")))
            .collect()
    } else {
        arms.iter()
            .map(|a| (a.name.clone(), a.base_link.clone(), a.tip_link.clone()))
            .collect()
    };
    if specs.is_empty() {
        return Err(ServiceError::invalid(
            "arms",
            "this URDF has no Baxter arms (base -> left_gripper / right_gripper): name each arm (base link, tip link, tool frame, finger joints)",
        ));
    }
    for (i, (name, base, tip)) in specs.iter().enumerate() {
        let kin = crate::robot::fk::Kinematics::new(model, base, tip)
            .map_err(|e| ServiceError::invalid(&format!("arms[{i}]"), e.to_string()))?;
        out.push(proto::ArmInfo {
            name: name.clone(),
            base_link: base.clone(),
            tip_link: tip.clone(),
            joints: kin.joint_names.clone(),
        });
    }
    Ok(proto::RobotInfo {
        id: model.id.clone(),
        name: model.name.clone(),
        arms: out,
        links: model.links.len() as u32,
        joints: model.joints.len() as u32,
    })
}

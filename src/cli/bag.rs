//! `detect` and `plan` on a recorded bag (ROS 1 `.bag` or MCAP): the frames of one topic,
//! detected on a reader thread and workers side by side, printed as one JSON line per frame in
//! recording order; or the plan for one chosen frame, with the robot state and camera pose the
//! bag recorded before it.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::mpsc;

use anyhow::{Context, Result, bail};

use holeplan::geometry::Iso3;
use holeplan::perception::io::bag::{BagError, Frame, FrameOptions, for_each_frame};
use holeplan::{DetectOptions, Intrinsics, Viewpoint, detect};

use super::progress::Progress;
use super::write_out;

/// The options every bag command takes.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct BagArgs {
    /// The frames' topic (sensor_msgs/PointCloud2 or a depth sensor_msgs/Image) in a .bag or
    /// .mcap file.
    #[arg(long)]
    topic: Option<String>,
    /// CameraInfo topic (default: camera_info beside --topic).
    #[arg(long)]
    camera_info_topic: Option<String>,
    #[arg(long, default_value = "/robot/joint_states")]
    joint_states_topic: String,
    /// The robot's base frame in /tf, for the camera's pose.
    #[arg(long, default_value = "base")]
    base_frame: String,
    /// Every Nth frame of the topic.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Skip frames earlier than this many seconds after the file's first message.
    #[arg(long)]
    from_s: Option<f64>,
    /// Stop after this many seconds from the file's first message.
    #[arg(long)]
    to_s: Option<f64>,
}

/// Whether `path` names a bag this module reads.
pub(crate) fn is_bag(path: &Path) -> bool {
    matches!(
        path.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("bag" | "mcap")
    )
}

impl BagArgs {
    pub(crate) fn base_frame(&self) -> &str {
        &self.base_frame
    }

    pub(crate) fn topic(&self) -> &str {
        self.topic.as_deref().unwrap_or_default()
    }

    fn frame_options(
        &self,
        intrinsics: Option<Intrinsics>,
        max_points: usize,
    ) -> Result<FrameOptions> {
        let Some(topic) = &self.topic else {
            bail!("a bag needs --topic (its PointCloud2 or depth Image topic)");
        };
        if self.from_s.is_some_and(|s| !s.is_finite() || s < 0.0) {
            bail!("--from-s must be a non-negative number of seconds");
        }
        if self.to_s.is_some_and(|s| !s.is_finite() || s < 0.0) {
            bail!("--to-s must be a non-negative number of seconds");
        }
        let mut o = FrameOptions::new(topic);
        o.camera_info_topic = self.camera_info_topic.clone();
        o.joint_states_topic = self.joint_states_topic.clone();
        o.base_frame = self.base_frame.clone();
        o.intrinsics = intrinsics;
        o.every = self.every;
        o.from_s = self.from_s;
        o.to_s = self.to_s;
        o.max_points = max_points;
        Ok(o)
    }
}

/// A pose as x y z qx qy qz qw (the `--base-from-camera` form).
fn pose_xyzq(p: &Iso3) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

fn frame_head(f: &Frame, topic: &str, pose: Option<&Iso3>) -> serde_json::Value {
    serde_json::json!({
        "frame": f.index,
        "topic": topic,
        "log_time_s": f.log_time_ns as f64 * 1e-9,
        "stamp_s": f.header.stamp_ns as f64 * 1e-9,
        "frame_id": f.header.frame_id,
        "base_from_camera": pose.map(pose_xyzq),
    })
}

/// `holeplan detect BAG --topic T`: one JSON line per selected frame, `{"frame", "topic",
/// "log_time_s", "stamp_s", "frame_id", "base_from_camera", "detection"}` (or `"error"`).
pub(crate) fn detect_bag(
    path: &Path,
    args: &BagArgs,
    intrinsics: Option<Intrinsics>,
    base_from_camera: Option<Iso3>,
    threads: usize,
) -> Result<()> {
    let opts = DetectOptions::default();
    let fopts = args.frame_options(intrinsics, opts.max_points.0)?;
    let threads = threads.clamp(1, 64);
    let (frames_tx, frames_rx) =
        mpsc::sync_channel::<(usize, Result<Frame, BagError>)>(threads * 2);
    let frames_rx = std::sync::Mutex::new(frames_rx);
    let (out_tx, out_rx) = mpsc::channel::<(usize, String, bool)>();
    let topic = fopts.topic.clone();
    let mut progress = Progress::new("frames", None);
    let failed = std::thread::scope(|s| -> Result<usize> {
        for _ in 0..threads {
            let out_tx = out_tx.clone();
            let frames_rx = &frames_rx;
            let (opts, topic) = (&opts, &topic);
            s.spawn(move || {
                loop {
                    let next = frames_rx.lock().map(|rx| rx.recv());
                    let Ok(Ok((seq, frame))) = next else { break };
                    let (line, ok) = match frame {
                        Err(e) => (serde_json::json!({"error": e.to_string()}), false),
                        Ok(f) => {
                            let pose = base_from_camera.or(f.base_from_camera);
                            let mut head = frame_head(&f, topic, pose.as_ref());
                            let view = Viewpoint {
                                base_from_camera: pose,
                                hand_camera: None,
                            };
                            match detect(&f.cloud, opts, &view) {
                                Ok(det) => {
                                    head["detection"] =
                                        serde_json::to_value(&det).unwrap_or_default();
                                    (head, true)
                                }
                                Err(e) => {
                                    head["error"] = e.to_string().into();
                                    (head, false)
                                }
                            }
                        }
                    };
                    if out_tx.send((seq, line.to_string(), ok)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(out_tx);
        // The printer: lines in recording order as they complete.
        let printer = s.spawn(move || -> Result<usize> {
            let mut pending = BTreeMap::new();
            let (mut next, mut failed) = (0usize, 0usize);
            for (seq, line, ok) in out_rx {
                pending.insert(seq, (line, ok));
                while let Some((line, ok)) = pending.remove(&next) {
                    failed += usize::from(!ok);
                    write_out(line)?;
                    next += 1;
                }
            }
            Ok(failed)
        });
        let mut seq = 0usize;
        let read = for_each_frame(path, &fopts, |frame| {
            progress.step();
            if frames_tx.send((seq, frame)).is_err() {
                return ControlFlow::Break(());
            }
            seq += 1;
            ControlFlow::Continue(())
        });
        drop(frames_tx);
        let printed = printer
            .join()
            .map_err(|_| anyhow::anyhow!("printer failed"))?;
        progress.finish();
        read.with_context(|| format!("reading {}", path.display()))?;
        printed
    })?;
    if failed > 0 {
        bail!("{failed} frame(s) failed (their lines say why)");
    }
    Ok(())
}

/// The `index`-th frame of the topic (its place among the topic's messages), read from a bag.
///
/// # Errors
/// As [`for_each_frame`]; no frame at that index.
pub(crate) fn one_frame(
    path: &Path,
    args: &BagArgs,
    intrinsics: Option<Intrinsics>,
    max_points: usize,
    index: usize,
) -> Result<Frame> {
    let mut fopts = args.frame_options(intrinsics, max_points)?;
    fopts.every = 1;
    let mut found = None;
    let mut seen = 0usize;
    for_each_frame(path, &fopts, |frame| {
        seen += 1;
        match frame {
            Ok(f) if f.index == index => {
                found = Some(Ok(f));
                ControlFlow::Break(())
            }
            Err(e) if seen == index + 1 => {
                found = Some(Err(e));
                ControlFlow::Break(())
            }
            _ => ControlFlow::Continue(()),
        }
    })
    .with_context(|| format!("reading {}", path.display()))?;
    match found {
        Some(f) => Ok(f?),
        None => bail!(
            "{}: topic {:?} has {seen} frame(s) in the range asked for, no frame {index}",
            path.display(),
            fopts.topic
        ),
    }
}

/// A frame's header as JSON, for the plan's output.
pub(crate) fn frame_json(f: &Frame, topic: &str, pose: &Iso3) -> serde_json::Value {
    frame_head(f, topic, Some(pose))
}

/// `holeplan bench bag BAG --topic T`: where the time of a bag's detection goes, per frame
/// (medians and totals, ms): reading and decoding the frame (the container, the message, the
/// cloud), detection, and the JSON line. JSON on stdout.
pub(crate) fn bench(path: &Path, args: &BagArgs, intrinsics: Option<Intrinsics>) -> Result<()> {
    use std::time::Instant;
    let opts = DetectOptions::default();
    let fopts = args.frame_options(intrinsics, opts.max_points.0)?;
    let (mut read_ms, mut detect_ms, mut json_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut bytes = 0usize;
    let all = Instant::now();
    let mut t = Instant::now();
    let mut failure = None;
    for_each_frame(path, &fopts, |frame| {
        read_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let f = match frame {
            Ok(f) => f,
            Err(e) => {
                failure = Some(e);
                return ControlFlow::Break(());
            }
        };
        let t1 = Instant::now();
        match detect(&f.cloud, &opts, &Viewpoint::default()) {
            Ok(det) => {
                detect_ms.push(t1.elapsed().as_secs_f64() * 1e3);
                let t2 = Instant::now();
                bytes += serde_json::to_string(&det).map(|s| s.len()).unwrap_or(0);
                json_ms.push(t2.elapsed().as_secs_f64() * 1e3);
            }
            Err(e) => {
                failure = Some(BagError::Frame {
                    topic: fopts.topic.clone(),
                    index: f.index,
                    message: e.to_string(),
                });
                return ControlFlow::Break(());
            }
        }
        t = Instant::now();
        ControlFlow::Continue(())
    })
    .with_context(|| format!("reading {}", path.display()))?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    let wall_s = all.elapsed().as_secs_f64();
    let stat = |v: &mut Vec<f64>| {
        let total: f64 = v.iter().sum();
        v.sort_by(f64::total_cmp);
        serde_json::json!({"median_ms": v.get(v.len() / 2), "total_ms": total})
    };
    let n = read_ms.len();
    write_out(serde_json::to_string_pretty(&serde_json::json!({
        "file": path.display().to_string(),
        "frames": n,
        "sequential_wall_s": wall_s,
        "sequential_frames_per_s": n as f64 / wall_s.max(1e-9),
        "read_and_decode": stat(&mut read_ms),
        "detect": stat(&mut detect_ms),
        "json": stat(&mut json_ms),
        "json_bytes_per_frame": bytes / n.max(1),
    }))?)
}

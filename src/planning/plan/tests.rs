use super::*;
use crate::perception::cloud::PointCloud;
use crate::perception::detect::{DetectOptions, Detection, Viewpoint, detect};
use crate::pipeline::{PlanInput, plan};
use crate::planning::check::{CheckArm, CheckReport, CheckSegment, check};
use crate::planning::plan::direction::tool_rotation;
use crate::planning::plan::search::{first_ik_options, free_ik};
use crate::robot::ik;
use std::sync::OnceLock;

struct Fixture {
    planner: Planner,
    cloud: PointCloud,
    det: Detection,
    camera: Iso3,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let scene = crate::synth::scene::demo_scene();
        let camera = scene.camera();
        let cloud = scene.render(1);
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(camera),
        )
        .unwrap();
        let planner = Planner::new(Arc::new(crate::robot::urdf::baxter().unwrap()));
        Fixture {
            planner,
            cloud,
            det,
            camera,
        }
    })
}

#[test]
fn a_pose_whose_first_ik_solution_collides_gets_a_free_one() {
    // Right-arm hand poses across the body, in front of the torso: the solution nearest
    // the untucked start often puts the elbow into the torso; the seeded search must find
    // a free one for such a pose.
    let f = fixture();
    let model = &*f.planner.model;
    let cm = &*f.planner.collision;
    let opts = PlanOptions::default();
    let arm = arm_setup(model, "right", false, &opts).unwrap();
    let state = RobotState::baxter_untucked();
    let (q_full, _) = full_joint_vector(model, &state, &arm.kin.joint_names, 0.01).unwrap();
    let q0: Vec<Real> = arm.joint_index.iter().map(|&j| q_full[j]).collect();
    let full = |q_arm: &[Real]| -> Vec<Real> {
        let mut q = q_full.clone();
        for (k, &j) in arm.joint_index.iter().enumerate() {
            q[j] = q_arm[k];
        }
        q
    };
    let env = Environment::default();
    let wide_opts = PlanOptions {
        ik_seeds: 64,
        ..opts.clone()
    };
    let mut found = 0;
    'poses: for x in [0.45, 0.55, 0.65] {
        for y in [0.0, 0.1, 0.2] {
            for z in [-0.1, 0.05, 0.2] {
                for roll in [0.0f64, 90.0, 180.0, 270.0] {
                    let rot = tool_rotation(&Vec3::x(), &Vec3::z(), true, roll.to_radians());
                    let target = Iso3::from_parts(nalgebra::Translation3::new(x, y, z), rot);
                    let first_opts = first_ik_options(&arm, opts.seed);
                    let Ok(first) = ik::solve(&arm.kin, &target, &q0, &first_opts) else {
                        continue;
                    };
                    if cm.self_collisions(model, &full(&first.q)).is_empty() {
                        continue;
                    }
                    let mut stats = SearchStats::default();
                    let mut example = String::new();
                    let ctx = Search {
                        planner: &f.planner,
                        arm: &arm,
                        opts: &wide_opts,
                        wider: false,
                        cancel: None,
                    };
                    let free = free_ik(&ctx, &full, &env, &target, &q0, &mut stats, &mut example);
                    if let Some(q) = free.first() {
                        assert!(cm.self_collisions(model, &full(q)).is_empty());
                        let tip = arm.kin.tip_pose_unchecked(q) * arm.tool;
                        assert!((tip.translation.vector - target.translation.vector).norm() < 1e-4);
                        assert!(tip.rotation.angle_to(&target.rotation) < 1e-3);
                        assert!(stats.in_collision >= 1, "{stats:?}");
                        found += 1;
                        if found >= 2 {
                            break 'poses;
                        }
                    }
                }
            }
        }
    }
    assert!(
        found >= 1,
        "no pose whose first solution collides got a free one"
    );
}

fn demo_plan(opts: &PlanOptions) -> Result<PlanOutcome, PlanFailure> {
    let f = fixture();
    let state = RobotState::baxter_untucked();
    plan(
        &f.planner,
        &PlanInput {
            detection: &f.det,
            cloud: &f.cloud,
            base_from_camera: f.camera,
            state: &state,
        },
        opts,
        None,
    )
}

/// Re-checks a plan's trajectory after `mutate`.
fn recheck(
    p: &Plan,
    mutate: impl Fn(&mut Vec<crate::planning::trajectory::TrajectoryPoint>),
    env_box: Option<(Iso3, [Real; 3])>,
    shift_goal_m: Real,
) -> CheckReport {
    let f = fixture();
    let opts = PlanOptions::default();
    let arm = arm_setup(
        &f.planner.model,
        &p.arm,
        p.gripper.inserted == Inserted::OneFinger,
        &opts,
    )
    .unwrap();
    let state = RobotState::baxter_untucked();
    let (mut q_full, _) =
        full_joint_vector(&f.planner.model, &state, &arm.kin.joint_names, 0.01).unwrap();
    for (j, v) in gripper::finger_joint_values(&f.planner.model, &p.arm, 0.0).unwrap() {
        q_full[j] = v;
    }
    let mut env = Environment::default();
    if let Some((pose, size)) = env_box {
        env.add_box(pose, size, 0.0);
    }
    let mut pts = p.trajectory.points.clone();
    let start = pts[0].positions.clone();
    mutate(&mut pts);
    let last = pts.len() - 1;
    let end = arm
        .kin
        .tip_pose_unchecked(&p.trajectory.points[last].positions)
        * arm.tool;
    let target = Iso3::translation(shift_goal_m, 0.0, 0.0) * end;
    let segs = [CheckSegment {
        name: "all",
        first: 0,
        last,
        env: &env,
        tool_target: Some(target),
    }];
    let ca = CheckArm {
        model: &f.planner.model,
        collision: &f.planner.collision,
        kin: &arm.kin,
        tool: arm.tool,
        joint_index: &arm.joint_index,
        base_q: &q_full,
        links: &arm.links,
        velocity_limits: &arm.velocity,
        acceleration_limits: &arm.acceleration,
    };
    check(&ca, &start, &pts, &segs)
}

fn failed(r: &CheckReport) -> Vec<&'static str> {
    r.items
        .iter()
        .filter(|i| !i.passed)
        .map(|i| i.name)
        .collect()
}

#[test]
fn demo_plan_is_checked_labelled_and_deterministic() {
    let o = demo_plan(&PlanOptions::default()).unwrap();
    let p = &o.plan;
    assert!(p.check.passed, "{}", p.check.failures());
    let names: Vec<&str> = p.segments.iter().map(|s| s.name).collect();
    assert_eq!(names, ["approach", "insert", "lift"]);
    assert_eq!(
        p.trajectory.joint_names,
        ["s0", "s1", "e0", "e1", "w0", "w1", "w2"].map(|j| format!("{}_{j}", p.arm))
    );
    // Segments join end to end over every point.
    assert_eq!(p.segments[0].first_point, 0);
    for w in p.segments.windows(2) {
        assert_eq!(w[0].last_point, w[1].first_point);
    }
    assert_eq!(
        p.segments.last().unwrap().last_point,
        p.trajectory.points.len() - 1
    );
    // The straight lift pulls up across the hole's axis (or, where that would draw the finger
    // back out, perpendicular to the finger), never back along the finger. (The turned lift's
    // tool point also swings forward with the turn: test
    // `the_lift_turns_the_finger_tip_up_unless_asked_not_to`.)
    let straight = demo_plan(&PlanOptions {
        lift_tip_up_deg: 0.0,
        ..Default::default()
    })
    .unwrap();
    let lift = &straight.plan.segments[2];
    let ins = &straight.plan.segments[1];
    let a = Vec3::from(ins.tool_pose_end.translation_m);
    let b = Vec3::from(lift.tool_pose_end.translation_m);
    let n = Vec3::from(straight.plan.hole.normal_base);
    let u = Vec3::from(straight.plan.hole.direction_base);
    let d = b - a;
    assert!(d.z > 0.05, "{d}");
    assert!(d.dot(&u) > -1e-3, "{d} against the finger {u}");
    assert!(d.dot(&n).abs() < 1e-3 || d.dot(&u).abs() < 1e-3, "{d}");
    // Same seed, same plan.
    let o2 = demo_plan(&PlanOptions::default()).unwrap();
    let q = |o: &PlanOutcome| -> Vec<Vec<Real>> {
        o.plan
            .trajectory
            .points
            .iter()
            .map(|p| p.positions.clone())
            .collect()
    };
    assert_eq!(q(&o), q(&o2));
    // The untouched trajectory passes the re-check too.
    let r = recheck(p, |_| {}, None, 0.0);
    assert!(r.passed, "{}", r.failures());
}

#[test]
fn checker_catches_each_violation() {
    let o = demo_plan(&PlanOptions::default()).unwrap();
    let p = &o.plan;
    let mid = p.trajectory.points.len() / 2;
    let r = recheck(p, |pts| pts[mid].positions[3] = 3.5, None, 0.0);
    assert!(failed(&r).contains(&"joint_limits"), "{:?}", failed(&r));
    let r = recheck(p, |pts| pts[mid].velocities[0] = 5.0, None, 0.0);
    assert!(failed(&r).contains(&"velocity_limits"), "{:?}", failed(&r));
    let r = recheck(p, |pts| pts[mid].accelerations[6] = 9.0, None, 0.0);
    assert!(
        failed(&r).contains(&"acceleration_limits"),
        "{:?}",
        failed(&r)
    );
    let r = recheck(p, |pts| pts[mid].positions[0] += 0.05, None, 0.0);
    assert!(failed(&r).contains(&"continuity"), "{:?}", failed(&r));
    let r = recheck(
        p,
        |pts| {
            let t = pts[mid].time_from_start_s;
            pts[mid + 1].time_from_start_s = t;
        },
        None,
        0.0,
    );
    assert!(failed(&r).contains(&"time_increases"), "{:?}", failed(&r));
    let r = recheck(p, |pts| pts[0].positions[1] += 0.01, None, 0.0);
    assert!(
        failed(&r).contains(&"starts_at_current_state"),
        "{:?}",
        failed(&r)
    );
    let r = recheck(
        p,
        |pts| pts.last_mut().unwrap().velocities[2] = 0.1,
        None,
        0.0,
    );
    assert!(
        failed(&r).contains(&"starts_and_ends_at_rest"),
        "{:?}",
        failed(&r)
    );
    // A box where the tool ends.
    let end = Vec3::from(p.segments[2].tool_pose_end.translation_m);
    let r = recheck(
        p,
        |_| {},
        Some((Iso3::translation(end.x, end.y, end.z), [0.1, 0.1, 0.1])),
        0.0,
    );
    assert!(failed(&r).contains(&"collision_free"), "{:?}", failed(&r));
    let r = recheck(p, |_| {}, None, 0.003);
    assert_eq!(failed(&r), ["goal_pose"]);
}

#[test]
fn refusals_carry_codes_and_numbers() {
    // Every hole too narrow for a 5 cm margin.
    let e = demo_plan(&PlanOptions {
        width_margin_m: 0.05,
        ..Default::default()
    })
    .unwrap_err();
    assert_eq!(e.code, FailureCode::HoleTooNarrow);
    assert!(e.message.contains("mm"), "{}", e.message);
    assert!(e.attempts.len() >= 2);
    // A bad robot state.
    let f = fixture();
    let state = RobotState::parse("left_s0=0.0").unwrap();
    let e = plan(
        &f.planner,
        &PlanInput {
            detection: &f.det,
            cloud: &f.cloud,
            base_from_camera: f.camera,
            state: &state,
        },
        &PlanOptions::default(),
        None,
    )
    .unwrap_err();
    assert_eq!(e.code, FailureCode::InvalidRobotState);
    assert!(e.message.contains("left_s1"), "{}", e.message);
    // Bad options.
    let e = demo_plan(&PlanOptions {
        velocity_scaling: 0.0,
        ..Default::default()
    })
    .unwrap_err();
    assert_eq!(e.code, FailureCode::InvalidOptions);
    // Values that pass a plain positivity check but would make planning unbounded.
    let with = |f: &dyn Fn(&mut PlanOptions)| {
        let mut o = PlanOptions::default();
        f(&mut o);
        o
    };
    for (o, name) in [
        (with(&|o| o.velocity_scaling = 1e-300), "velocity_scaling"),
        (
            with(&|o| o.acceleration_scaling = 1e-5),
            "acceleration_scaling",
        ),
        (
            with(&|o| o.insert_target_padding_m = 100.0),
            "insert_target_padding_m",
        ),
        (with(&|o| o.approach_time_s = 1e308), "approach_time_s"),
        (
            with(&|o| o.roll_samples_each_side = 1_000_000),
            "roll_samples_each_side",
        ),
    ] {
        let e = validate_options(&o).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
    }
    assert!(validate_options(&PlanOptions::default()).is_ok());
    // Too vertical to lift when a lift is required.
    let e = demo_plan(&PlanOptions {
        min_lift_axis_angle_deg: 89.0,
        require_lift: true,
        ..Default::default()
    })
    .unwrap_err();
    assert!(
        e.attempts
            .iter()
            .any(|a| a.hole_id == 0 && a.code == Some(FailureCode::HoleTooVertical)),
        "{:?}",
        e.attempts
    );
    // Without the requirement, the plan ends after the insertion and says why.
    let o = demo_plan(&PlanOptions {
        min_lift_axis_angle_deg: 89.0,
        ..Default::default()
    })
    .unwrap();
    assert!(o.plan.lift_skipped.is_some());
    assert_eq!(o.plan.segments.len(), 2);
}

#[test]
fn recorded_lines_say_what_became_of_each_candidate() {
    // Off by default: nothing recorded.
    let o = demo_plan(&PlanOptions::default()).unwrap();
    assert!(o.attempts.iter().all(|a| a.lines.is_empty()));
    // With the target grown by 10 cm, no insertion gets through: every line tried is
    // recorded with what stopped it, the blocked ones with their fraction and the arm.
    let e = demo_plan(&PlanOptions {
        insert_target_padding_m: 0.1,
        record_lines: true,
        ..Default::default()
    })
    .unwrap_err();
    let lines: Vec<&TriedLine> = e.attempts.iter().flat_map(|a| &a.lines).collect();
    assert!(!lines.is_empty(), "{}", e.message);
    assert!(lines.iter().all(|l| l.outcome != LineOutcome::Planned));
    let blocked: Vec<&&TriedLine> = lines
        .iter()
        .filter(|l| l.outcome == LineOutcome::InsertionBlocked)
        .collect();
    assert!(!blocked.is_empty(), "{}", e.message);
    for l in blocked {
        assert!(l.fraction.is_some_and(|f| (0.0..1.0).contains(&f)));
        assert_eq!(l.arm_base.last(), Some(&l.pre_insertion_base));
    }
    // The planned demo records its chosen line, with the arm at its pre-insertion pose
    // ending at the line's start.
    let o = demo_plan(&PlanOptions {
        record_lines: true,
        ..Default::default()
    })
    .unwrap();
    let planned: Vec<&TriedLine> = o
        .attempts
        .iter()
        .filter(|a| a.arm == o.plan.arm)
        .flat_map(|a| &a.lines)
        .filter(|l| l.outcome == LineOutcome::Planned)
        .collect();
    assert_eq!(planned.len(), 1);
    let l = planned[0];
    assert_eq!(l.arm_base.last(), Some(&l.pre_insertion_base));
    assert!((l.tilt_deg - o.plan.hole.tilt_deg).abs() < 1e-9);
}

#[test]
fn option_names_parse_as_the_json_and_the_cli_spell_them() {
    assert_eq!("one-finger".parse::<Opening>(), Ok(Opening::OneFinger));
    assert_eq!("one_finger".parse::<Opening>(), Ok(Opening::OneFinger));
    assert_eq!("auto".parse::<ArmChoice>(), Ok(ArmChoice::Auto));
    assert_eq!("cuboid".parse::<ReachingPoint>(), Ok(ReachingPoint::Cuboid));
    let e = "sideways".parse::<ArmChoice>().unwrap_err();
    assert!(e.contains("left, right, auto"), "{e}");
    // Every name parses back to a distinct choice.
    let parsed: Vec<Opening> = Opening::NAMES.iter().map(|n| n.parse().unwrap()).collect();
    assert_eq!(
        parsed,
        vec![Opening::Closed, Opening::OneFinger, Opening::Auto]
    );
}

#[test]
fn the_insertion_goes_deep_where_the_line_is_free_and_stops_short_of_a_block() {
    // How far past the reaching point, along the finger, the insertion ends (<= 0).
    let past_m = |o: &PlanOutcome| {
        let h = &o.plan.hole;
        (Vec3::from(h.insertion_end_base) - Vec3::from(h.reaching_point_base))
            .dot(&Vec3::from(h.direction_base))
    };
    let with_deep = |tip_past_rim_deep_m: Real| {
        demo_plan(&PlanOptions {
            tip_past_rim_deep_m,
            ..Default::default()
        })
        .unwrap()
    };
    let standard = with_deep(0.04);
    // 4 mm deeper the demo's line is free: the insertion ends there.
    let free = with_deep(0.044);
    assert_eq!(
        standard.plan.hole.direction_base,
        free.plan.hole.direction_base
    );
    let extra_m = past_m(&free) - past_m(&standard);
    assert!((extra_m - 0.004).abs() < 1e-3, "{extra_m}");
    // 3 cm deeper (the default) the line is blocked: the insertion stops a step short of the
    // block, deeper than the standard end and not as deep as aimed.
    let deep = with_deep(PlanOptions::default().tip_past_rim_deep_m);
    assert_eq!(
        standard.plan.hole.direction_base,
        deep.plan.hole.direction_base
    );
    let extra_m = past_m(&deep) - past_m(&standard);
    assert!(extra_m > 0.004 && extra_m < 0.025, "{extra_m}");
    // Aimed past the reaching point, the tool point stops at it at most.
    let far = with_deep(0.5);
    let e = past_m(&far);
    assert!(e <= 1e-3 && e >= past_m(&standard) - 1e-3, "{e}");
    for o in [&free, &deep, &far] {
        assert!(o.plan.check.passed, "{}", o.plan.check.failures());
    }
}

#[test]
fn the_lift_turns_the_finger_tip_up_unless_asked_not_to() {
    // The finger's pitch above the horizontal (degrees) at the trajectory's last point.
    let end_pitch_deg = |o: &PlanOutcome| {
        let p = &o.plan;
        let f = fixture();
        let arm = arm_setup(
            &f.planner.model,
            &p.arm,
            p.gripper.inserted == Inserted::OneFinger,
            &PlanOptions::default(),
        )
        .unwrap();
        let last = p.trajectory.points.last().unwrap();
        let end = arm.kin.tip_pose_unchecked(&last.positions) * arm.tool;
        (end.rotation * Vec3::z()).z.asin().to_degrees()
    };
    let entry_pitch_deg = |o: &PlanOutcome| o.plan.hole.direction_base[2].asin().to_degrees();
    let straight = demo_plan(&PlanOptions {
        lift_tip_up_deg: 0.0,
        ..Default::default()
    })
    .unwrap();
    assert!(
        (end_pitch_deg(&straight) - entry_pitch_deg(&straight)).abs() < 0.1,
        "a straight lift keeps the orientation: {} against {}",
        end_pitch_deg(&straight),
        entry_pitch_deg(&straight)
    );
    let turned = demo_plan(&PlanOptions::default()).unwrap();
    let (entry, end) = (entry_pitch_deg(&turned), end_pitch_deg(&turned));
    assert!(entry < 19.0, "the demo's finger enters at {entry} deg");
    // The full turn or half of it (when the full one is blocked).
    let full = 20.0f64.min(entry + direction::MAX_LIFT_TURN_DEG);
    assert!(
        (end - full).abs() < 0.1 || (end - 0.5 * (entry + full)).abs() < 0.1,
        "entered at {entry} deg, ends at {end} deg"
    );
    assert!(turned.plan.check.passed, "{}", turned.plan.check.failures());
}

/// The plan reports the finger's lowest pitch over the lift (its entry or the lift's end), and
/// a lift that droops below `max_lift_droop_deg` does not end the search: asked for a finger a
/// degree higher than the first plan's, the search records that plan's line as drooping and
/// returns either a plan that stays higher or, found none, that same line.
#[test]
fn a_drooping_lift_goes_on_searching_and_is_kept_only_when_nothing_else_plans() {
    let with = |max_droop_deg: Real| {
        demo_plan(&PlanOptions {
            arm: ArmChoice::Left,
            max_lift_droop_deg: max_droop_deg,
            record_lines: true,
            ..Default::default()
        })
        .unwrap()
    };
    let planned = |o: &PlanOutcome, outcome: LineOutcome| -> Vec<(Real, Real, Real)> {
        o.attempts
            .iter()
            .flat_map(|a| &a.lines)
            .filter(|l| l.outcome == outcome)
            .map(|l| (l.tilt_deg, l.azimuth_deg, l.roll_offset_deg))
            .collect()
    };
    let first = with(90.0);
    let p = &first.plan;
    let lowest = p.lift_lowest_pitch_deg.expect("the demo's plan lifts");
    let entry = p.hole.direction_base[2].asin().to_degrees();
    assert!(lowest <= entry + 1e-9, "{lowest} above the entry's {entry}");
    assert!(planned(&first, LineOutcome::PlannedLiftDroops).is_empty());
    let first_line = (p.hole.tilt_deg, p.hole.azimuth_deg, p.hole.roll_offset_deg);
    assert_eq!(planned(&first, LineOutcome::Planned), vec![first_line]);

    let strict = with(-(lowest + 1.0));
    let drooping = planned(&strict, LineOutcome::PlannedLiftDroops);
    let kept = planned(&strict, LineOutcome::Planned);
    assert_eq!(kept.len(), 1, "{kept:?}");
    let s = &strict.plan;
    let s_lowest = s.lift_lowest_pitch_deg.unwrap();
    if s_lowest >= lowest + 1.0 {
        assert!(drooping.contains(&first_line), "{drooping:?}");
    } else {
        assert_eq!(kept, vec![first_line], "the fallback is the first plan");
        assert!((s_lowest - lowest).abs() < 1e-9);
    }
    assert!(s.check.passed, "{}", s.check.failures());
}

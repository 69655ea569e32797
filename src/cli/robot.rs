//! `fk`, `ik`, `gripper` and `acm`: the robot model on its own, as JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};

use holeplan::geometry::parse_pose;

use super::write_out;

#[derive(clap::Args)]
pub(crate) struct FkArgs {
    #[arg(long, default_value = "left")]
    arm: String,
    /// Seven joint values s0,s1,e0,e1,w0,w1,w2 (radians).
    #[arg(long, allow_hyphen_values = true)]
    joints: String,
    /// Only this link (default: every link of the chain).
    #[arg(long)]
    link: Option<String>,
    /// Another URDF instead of the embedded Baxter.
    #[arg(long)]
    urdf: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct IkArgs {
    #[arg(long, default_value = "left")]
    arm: String,
    /// Target pose x,y,z,qx,qy,qz,qw of {arm}_gripper in the base frame.
    #[arg(long, allow_hyphen_values = true)]
    pose: String,
    /// Seed joint values (default: the middle of each range).
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<String>,
    /// Time budget, milliseconds.
    #[arg(long, default_value_t = 5.0)]
    timeout_ms: f64,
    /// Leave the roll about the gripper's z axis free.
    #[arg(long)]
    free_roll: bool,
    #[arg(long)]
    urdf: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct GripperArgs {
    #[arg(long, default_value = "left")]
    arm: String,
    /// Each finger's travel from closed, metres (0 = closed, at most 0.0208).
    #[arg(long, default_value_t = 0.0)]
    opening_m: f64,
    /// Another URDF instead of the embedded Baxter.
    #[arg(long)]
    urdf: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct AcmArgs {
    #[arg(long, default_value_t = 2000)]
    samples: usize,
}

pub(crate) fn fk(a: FkArgs) -> Result<()> {
    let FkArgs {
        arm,
        joints,
        link,
        urdf,
    } = a;
    let model = load_model(urdf.as_deref())?;
    let k = arm_chain(&model, &arm)?;
    let q = parse_list(&joints, "joints")?;
    let poses = k.link_poses(&q)?;
    let mut names = k.link_names.clone();
    names.push(format!("{arm}_gripper"));
    let out: Vec<serde_json::Value> = names
        .iter()
        .zip(&poses)
        .filter(|(n, _)| link.as_deref().is_none_or(|l| l == n.as_str()))
        .map(|(n, p)| serde_json::json!({"link": n, "base_from_link": holeplan::geometry::PoseJson::from(p)}))
        .collect();
    if out.is_empty() {
        anyhow::bail!(
            "link {:?} is not on the {arm} arm's chain (links: {})",
            link.unwrap_or_default(),
            names.join(", ")
        );
    }
    out!(
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({"arm": arm, "joints": k.joint_names, "positions_rad": q, "links": out})
        )?
    );
    Ok(())
}

pub(crate) fn ik(a: IkArgs) -> Result<()> {
    let IkArgs {
        arm,
        pose,
        seed,
        timeout_ms,
        free_roll,
        urdf,
    } = a;
    let model = load_model(urdf.as_deref())?;
    let k = arm_chain(&model, &arm)?;
    let target = parse_pose(&pose)?;
    let seed = match seed {
        Some(s) => parse_list(&s, "seed")?,
        None => k.mid_range(),
    };
    let opts = holeplan::robot::ik::IkOptions {
        timeout_s: timeout_ms / 1e3,
        free_axis_in_tool: free_roll.then(holeplan::geometry::Vec3::z),
        ..Default::default()
    };
    let sol = holeplan::robot::ik::solve(&k, &target, &seed, &opts)?;
    out!(
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({"arm": arm, "joints": k.joint_names, "solution": sol})
        )?
    );
    Ok(())
}

pub(crate) fn gripper(a: GripperArgs) -> Result<()> {
    let GripperArgs {
        arm,
        opening_m,
        urdf,
    } = a;
    let model = load_model(urdf.as_deref())?;
    let cs = holeplan::robot::gripper::cross_section(&model, &arm, opening_m)?;
    let tool = holeplan::robot::gripper::tool_in_tip(
        &model,
        &arm,
        opening_m,
        holeplan::robot::gripper::DEFAULT_TOOL_DISTANCE_M,
    )?;
    out!(
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({"cross_section": cs, "gripper_from_tool": holeplan::geometry::PoseJson::from(&tool)})
        )?
    );
    Ok(())
}

pub(crate) fn acm(a: AcmArgs) -> Result<()> {
    let AcmArgs { samples } = a;
    use holeplan::robot::collision::{
        AllowReason, BAXTER_SRDF, CollisionModel, srdf_disabled_pairs,
    };
    let model = holeplan::robot::urdf::baxter()?;
    let t = std::time::Instant::now();
    let cm = CollisionModel::new(&model, samples, 3);
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let name = |l: usize| model.links[l].name.clone();
    let ours: std::collections::BTreeSet<(String, String)> = cm
        .allowed
        .iter()
        .map(|&(a, b, _)| {
            let (x, y) = (name(a), name(b));
            if x < y { (x, y) } else { (y, x) }
        })
        .collect();
    let geometric: std::collections::BTreeSet<String> = model
        .links
        .iter()
        .filter(|l| !l.collisions.is_empty())
        .map(|l| l.name.clone())
        .collect();
    let srdf: std::collections::BTreeSet<(String, String)> = srdf_disabled_pairs(BAXTER_SRDF)
        .into_iter()
        .filter(|p| geometric.contains(&p.0) && geometric.contains(&p.1))
        .map(|p| if p.0 < p.1 { (p.0, p.1) } else { (p.1, p.0) })
        .collect();
    let both = ours.intersection(&srdf).count();
    let count = |r: AllowReason| cm.allowed.iter().filter(|x| x.2 == r).count();
    out!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "samples": samples,
            "build_ms": build_ms,
            "links_with_geometry": geometric.len(),
            "allowed_pairs": ours.len(),
            "by_reason": {"adjacent": count(AllowReason::Adjacent), "default": count(AllowReason::Default), "never": count(AllowReason::Never), "always": count(AllowReason::Always)},
            "checked_shape_pairs": cm.checked_pairs(),
            "srdf_pairs_between_links_with_geometry": srdf.len(),
            "in_both": both,
            "ours_not_in_srdf": ours.difference(&srdf).cloned().collect::<Vec<_>>(),
            "srdf_not_in_ours": srdf.difference(&ours).cloned().collect::<Vec<_>>(),
        }))?
    );
    Ok(())
}

pub(crate) fn load_model(
    urdf: Option<&std::path::Path>,
) -> Result<holeplan::robot::model::RobotModel> {
    Ok(match urdf {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let meshes = holeplan::robot::urdf::MeshSource {
                directory: p.parent().map(|d| d.to_path_buf()),
            };
            holeplan::robot::urdf::model_from_urdf(&text, &meshes)?
        }
        None => holeplan::robot::urdf::baxter()?,
    })
}

pub(crate) fn arm_chain(
    model: &holeplan::robot::model::RobotModel,
    arm: &str,
) -> Result<holeplan::robot::fk::Kinematics> {
    if arm != "left" && arm != "right" {
        return Err(holeplan::robot::error::RobotError::UnknownArm(arm.to_string()).into());
    }
    Ok(holeplan::robot::fk::Kinematics::new(
        model,
        "base",
        &format!("{arm}_gripper"),
    )?)
}

pub(crate) fn parse_list(text: &str, what: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: {s:?} is not a number"))
        })
        .collect()
}

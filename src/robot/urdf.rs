//! Every conversion from URDF text to a [`RobotModel`]: joints, limits, collision shapes, and
//! mesh files (`package://` paths resolve to the embedded Baxter meshes, other paths against a
//! mesh directory). Errors name the offending element; `urdf-rs` errors are wrapped.

use std::path::{Path, PathBuf};

use nalgebra::{Translation3, UnitQuaternion};
use sha2::{Digest, Sha256};

use crate::geometry::{Iso3, Real, Vec3};
use crate::robot::error::RobotError;
use crate::robot::model::{Collision, Joint, JointKind, Limits, Link, RobotModel, Shape};

/// Baxter with electric grippers (extended narrow fingers; left paddle tips, right half-round
/// tips), from RethinkRobotics/baxter_common (BSD 3-clause, see `data/baxter/LICENSE.baxter_common`).
pub const BAXTER_URDF: &str = include_str!("../../data/baxter/baxter_electric_gripper.urdf");
const BAXTER_MESHES: [(&str, &[u8]); 2] = [
    (
        "base_link_collision",
        include_bytes!("../../data/baxter/meshes/torso/base_link_collision.STL"),
    ),
    (
        "pedestal_link_collision",
        include_bytes!("../../data/baxter/meshes/base/pedestal_link_collision.STL"),
    ),
];

/// Where meshes that are not embedded are looked up.
#[derive(Debug, Clone, Default)]
pub struct MeshSource {
    pub directory: Option<PathBuf>,
}

fn iso(p: &urdf_rs::Pose) -> Iso3 {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    Iso3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

/// Why an STL file gave no vertices.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StlError {
    #[error("STL is neither binary nor text")]
    NotStl,
    #[error("bad vertex line {0:?}")]
    BadVertex(String),
    #[error("STL holds no triangles")]
    Empty,
}

/// Vertices of an STL file (binary or ASCII), scaled.
///
/// # Errors
/// A truncated or malformed file.
pub fn stl_vertices(bytes: &[u8], scale: [Real; 3]) -> Result<Vec<[f32; 3]>, StlError> {
    let mut out = Vec::new();
    let binary_len = |b: &[u8]| {
        (b.len() >= 84).then(|| 84 + 50 * u32::from_le_bytes([b[80], b[81], b[82], b[83]]) as usize)
    };
    if binary_len(bytes) == Some(bytes.len()) {
        let n = (bytes.len() - 84) / 50;
        for t in 0..n {
            let r = &bytes[84 + 50 * t + 12..84 + 50 * t + 48];
            for v in 0..3 {
                let f = |k: usize| {
                    f32::from_le_bytes([
                        r[12 * v + 4 * k],
                        r[12 * v + 4 * k + 1],
                        r[12 * v + 4 * k + 2],
                        r[12 * v + 4 * k + 3],
                    ])
                };
                out.push([
                    f(0) * scale[0] as f32,
                    f(1) * scale[1] as f32,
                    f(2) * scale[2] as f32,
                ]);
            }
        }
        return Ok(out);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| StlError::NotStl)?;
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.first() == Some(&"vertex") && t.len() == 4 {
            let v: Result<Vec<f32>, _> = t[1..].iter().map(|s| s.parse::<f32>()).collect();
            let v = v.map_err(|_| StlError::BadVertex(line.to_string()))?;
            out.push([
                v[0] * scale[0] as f32,
                v[1] * scale[1] as f32,
                v[2] * scale[2] as f32,
            ]);
        }
    }
    if out.is_empty() {
        return Err(StlError::Empty);
    }
    Ok(out)
}

fn mesh_vertices(
    filename: &str,
    scale: [Real; 3],
    src: &MeshSource,
) -> Result<Vec<[f32; 3]>, RobotError> {
    let stem = Path::new(filename)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    if filename.starts_with("package://")
        && let Some((_, bytes)) = BAXTER_MESHES.iter().find(|(n, _)| *n == stem)
    {
        return stl_vertices(bytes, scale)
            .map_err(|e| RobotError::MalformedUrdf(format!("mesh {filename}: {e}")));
    }
    let Some(dir) = &src.directory else {
        return Err(RobotError::UnresolvedMesh(filename.into()));
    };
    let rel = filename
        .strip_prefix("package://")
        .unwrap_or(filename)
        .trim_start_matches("file://");
    let path = dir.join(rel);
    let path = if path.exists() {
        path
    } else {
        dir.join(Path::new(rel).file_name().unwrap_or_default())
    };
    let bytes = std::fs::read(&path).map_err(|_| RobotError::UnresolvedMesh(filename.into()))?;
    stl_vertices(&bytes, scale)
        .map_err(|e| RobotError::MalformedUrdf(format!("mesh {filename}: {e}")))
}

/// SHA-256 of a URDF text, hex: the model id.
pub fn urdf_id(text: &str) -> String {
    let d = Sha256::digest(text.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Deepest element nesting a URDF may have (Baxter's is 6); deeper input is refused before any
/// recursive step sees it.
const MAX_URDF_DEPTH: usize = 64;

/// Rewrites well-formed URDF text with every element under its local name, only the attributes
/// without a namespace, text escaped, and no comments, processing instructions or DTD: the same
/// robot for urdf-rs, with nothing its XML layer can trip on.
///
/// # Errors
/// Malformed XML (roxmltree's message, with the line and column), a root that is not `robot`, or
/// nesting deeper than [`MAX_URDF_DEPTH`].
fn namespace_free_urdf(text: &str) -> Result<String, RobotError> {
    let opts = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..Default::default()
    };
    let doc = roxmltree::Document::parse_with_options(text, opts)
        .map_err(|e| RobotError::MalformedUrdf(format!("malformed XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(RobotError::MalformedUrdf(format!(
            "the root element is <{}>, not <robot>",
            root.tag_name().name()
        )));
    }
    let mut out = String::with_capacity(text.len());
    // Iterative walk: (node, entering) pairs, so hostile nesting cannot exhaust the stack.
    let mut stack: Vec<(roxmltree::Node, bool, usize)> = vec![(root, true, 1)];
    while let Some((node, entering, depth)) = stack.pop() {
        if depth > MAX_URDF_DEPTH {
            return Err(RobotError::MalformedUrdf(format!(
                "elements nest deeper than {MAX_URDF_DEPTH} levels"
            )));
        }
        if node.is_text() {
            crate::xml::push_escaped(&mut out, node.text().unwrap_or_default());
            continue;
        }
        if !node.is_element() {
            continue;
        }
        let name = node.tag_name().name();
        if !entering {
            out.push_str("</");
            out.push_str(name);
            out.push('>');
            continue;
        }
        out.push('<');
        out.push_str(name);
        for a in node.attributes().filter(|a| a.namespace().is_none()) {
            out.push(' ');
            out.push_str(a.name());
            out.push_str("=\"");
            crate::xml::push_escaped(&mut out, a.value());
            out.push('"');
        }
        out.push('>');
        stack.push((node, false, depth));
        let children: Vec<_> = node.children().collect();
        for c in children.into_iter().rev() {
            stack.push((c, true, depth + 1));
        }
    }
    Ok(out)
}

/// Parses a URDF into a model.
///
/// # Errors
/// Malformed XML, unknown links, a link with two parents, NaN or inverted limits, a zero axis,
/// or a mesh that cannot be resolved (a link whose meshes cannot be found but which has
/// primitive shapes keeps those, with the mesh dropped).
pub fn model_from_urdf(text: &str, meshes: &MeshSource) -> Result<RobotModel, RobotError> {
    // urdf-rs 0.10 parses with RustyXML 0.3, whose re-serialisation step panics on some
    // namespace declarations (found by fuzzing). The text is therefore read first by roxmltree
    // (a strict, namespace-aware parser with entity limits) and handed to urdf-rs rewritten
    // without namespaces; the catch below stays as a second line for anything else in that layer.
    let clean = namespace_free_urdf(text)?;
    let parsed = std::panic::catch_unwind(|| urdf_rs::read_from_string(&clean)).map_err(|p| {
        let why = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "the XML parser failed".into());
        RobotError::MalformedUrdf(format!("the XML parser failed on this input: {why}"))
    })?;
    let robot = parsed.map_err(|e| RobotError::MalformedUrdf(e.to_string()))?;
    let mut links: Vec<Link> = Vec::with_capacity(robot.links.len());
    let mut index = std::collections::HashMap::new();
    for l in &robot.links {
        if index.insert(l.name.clone(), links.len()).is_some() {
            return Err(RobotError::MalformedUrdf(format!(
                "link {:?} is defined twice",
                l.name
            )));
        }
        let mut collisions = Vec::new();
        let has_primitive = l
            .collision
            .iter()
            .any(|c| !matches!(c.geometry, urdf_rs::Geometry::Mesh { .. }));
        for c in &l.collision {
            let shape = match &c.geometry {
                urdf_rs::Geometry::Box { size } => Shape::Box { size_m: size.0 },
                urdf_rs::Geometry::Cylinder { radius, length }
                | urdf_rs::Geometry::Capsule { radius, length } => Shape::Cylinder {
                    radius_m: *radius,
                    length_m: *length,
                },
                urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius_m: *radius },
                urdf_rs::Geometry::Mesh { filename, scale } => {
                    let s = scale.as_ref().map(|v| v.0).unwrap_or([1.0; 3]);
                    match mesh_vertices(filename, s, meshes) {
                        Ok(v) => {
                            collisions.push(Collision {
                                link_from_shape: iso(&c.origin),
                                shape: Shape::Mesh {
                                    source: filename.clone(),
                                    vertices: v.len(),
                                },
                                mesh_vertices: v,
                            });
                            continue;
                        }
                        Err(_) if has_primitive => continue,
                        Err(e) => return Err(e),
                    }
                }
            };
            collisions.push(Collision {
                link_from_shape: iso(&c.origin),
                shape,
                mesh_vertices: Vec::new(),
            });
        }
        links.push(Link {
            name: l.name.clone(),
            parent_joint: None,
            collisions,
        });
    }
    let mut joints = Vec::with_capacity(robot.joints.len());
    for j in &robot.joints {
        let parent = *index
            .get(&j.parent.link)
            .ok_or_else(|| RobotError::MissingLink(j.parent.link.clone()))?;
        let child = *index
            .get(&j.child.link)
            .ok_or_else(|| RobotError::MissingLink(j.child.link.clone()))?;
        let kind = match &j.joint_type {
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            other => {
                return Err(RobotError::BadJoint {
                    joint: j.name.clone(),
                    message: format!("{other:?} joints are not supported"),
                });
            }
        };
        let bad = |m: String| RobotError::BadJoint {
            joint: j.name.clone(),
            message: m,
        };
        let axis = Vec3::from(j.axis.xyz.0);
        if kind != JointKind::Fixed && !(axis.norm().is_finite() && axis.norm() > 1e-9) {
            return Err(bad("axis is zero or not finite".into()));
        }
        let l = &j.limit;
        let (lower, upper) = match kind {
            JointKind::Continuous => (Real::NEG_INFINITY, Real::INFINITY),
            JointKind::Fixed => (0.0, 0.0),
            _ => (l.lower, l.upper),
        };
        if lower.is_nan() || upper.is_nan() || l.velocity.is_nan() || l.effort.is_nan() {
            return Err(bad("a limit is NaN".into()));
        }
        if lower > upper {
            return Err(bad(format!(
                "lower limit {lower} is above upper limit {upper}"
            )));
        }
        let o = iso(&j.origin);
        if !(o.translation.vector.iter().all(|v| v.is_finite())) {
            return Err(bad("origin is not finite".into()));
        }
        if let Some(prev) = links[child].parent_joint {
            let _ = prev;
            return Err(RobotError::NotATree {
                link: links[child].name.clone(),
                count: 2,
            });
        }
        links[child].parent_joint = Some(joints.len());
        let axis = if kind == JointKind::Fixed {
            Vec3::z()
        } else {
            axis.normalize()
        };
        joints.push(Joint {
            name: j.name.clone(),
            kind,
            parent,
            child,
            parent_from_joint: o,
            axis: [axis.x, axis.y, axis.z],
            limits: Limits {
                lower,
                upper,
                velocity: l.velocity,
                effort: l.effort,
            },
        });
    }
    Ok(RobotModel::new(
        robot.name.clone(),
        urdf_id(text),
        links,
        joints,
    ))
}

/// The embedded Baxter model.
///
/// # Errors
/// Never for the embedded file (a test checks it); the `Result` keeps callers uniform.
pub fn baxter() -> Result<RobotModel, RobotError> {
    model_from_urdf(BAXTER_URDF, &MeshSource::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baxter_loads_with_both_arms_and_its_collision_meshes() {
        let m = baxter().unwrap();
        for arm in ["left", "right"] {
            let c = m.chain("base", &format!("{arm}_gripper")).unwrap();
            let names: Vec<&str> = c
                .active
                .iter()
                .map(|&j| m.joints[j].name.as_str())
                .collect();
            let expect: Vec<String> = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]
                .iter()
                .map(|s| format!("{arm}_{s}"))
                .collect();
            assert_eq!(names, expect);
        }
        let torso = m.link("torso").unwrap();
        assert!(
            m.links[torso]
                .collisions
                .iter()
                .any(|c| matches!(c.shape, Shape::Mesh { .. }) && !c.mesh_vertices.is_empty())
        );
        assert_eq!(m.id.len(), 64);
    }

    #[test]
    fn namespaces_comments_and_entities_read_as_the_plain_robot() {
        let plain = r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="2"/></joint></robot>"#;
        let decorated = r#"<?xml version="1.0"?>
<!DOCTYPE robot [<!ENTITY lo "-1">]>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="r">
  <!-- a comment -->
  <xacro:property name="p" value="1"/>
  <link name="a" xacro:note="x"/><link name="b"/>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
    <limit lower="&lo;" upper="1" effort="1" velocity="2"/></joint>
</robot>"#;
        let m0 = model_from_urdf(plain, &MeshSource::default()).unwrap();
        let m1 = model_from_urdf(decorated, &MeshSource::default()).unwrap();
        assert_eq!(m0.joints.len(), m1.joints.len());
        assert_eq!(m1.joints[0].limits.lower, -1.0);
        assert_eq!(m0.links.len(), m1.links.len());
        // The fuzzer's inputs that made urdf-rs's XML layer panic are plain errors now.
        for f in ["unbound-namespace-prefix", "unbound-namespace-prefix-2"] {
            let path = format!("{}/fuzz/regressions/urdf/{f}", env!("CARGO_MANIFEST_DIR"));
            let text = String::from_utf8_lossy(&std::fs::read(path).unwrap()).into_owned();
            assert!(matches!(
                model_from_urdf(&text, &MeshSource::default()),
                Err(RobotError::MalformedUrdf(_))
            ));
        }
        let deep = format!("<robot>{}{}</robot>", "<a>".repeat(100), "</a>".repeat(100));
        let e = model_from_urdf(&deep, &MeshSource::default()).unwrap_err();
        assert!(e.to_string().contains("deeper than"), "{e}");
        let e = model_from_urdf("<robo/>", &MeshSource::default()).unwrap_err();
        assert!(e.to_string().contains("not <robot>"), "{e}");
    }

    #[test]
    fn bad_urdfs_name_the_problem() {
        assert!(matches!(
            model_from_urdf("<robot", &MeshSource::default()),
            Err(RobotError::MalformedUrdf(_))
        ));
        let nan = r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="NaN" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        assert!(matches!(
            model_from_urdf(nan, &MeshSource::default()),
            Err(RobotError::BadJoint { .. })
        ));
        let missing = r#"<robot name="r"><link name="a"/><joint name="j" type="fixed"><parent link="a"/><child link="zz"/></joint></robot>"#;
        assert_eq!(
            model_from_urdf(missing, &MeshSource::default()).unwrap_err(),
            RobotError::MissingLink("zz".into())
        );
        let two = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/><joint name="j1" type="fixed"><parent link="a"/><child link="c"/></joint><joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint></robot>"#;
        assert!(matches!(
            model_from_urdf(two, &MeshSource::default()),
            Err(RobotError::NotATree { .. })
        ));
        let mesh = r#"<robot name="r"><link name="a"><collision><geometry><mesh filename="package://x/y.stl"/></geometry></collision></link></robot>"#;
        assert_eq!(
            model_from_urdf(mesh, &MeshSource::default()).unwrap_err(),
            RobotError::UnresolvedMesh("package://x/y.stl".into())
        );
        let m = baxter().unwrap();
        assert!(matches!(
            m.chain("left_gripper", "base"),
            Err(RobotError::NoChain { .. })
        ));
        assert!(matches!(
            m.chain("base", "nope"),
            Err(RobotError::MissingLink(_))
        ));
    }
}

//! The read-only robot model: links, joints, limits and collision geometry of a URDF, and
//! serial chains between two links. Built once (see `urdf`) and shared behind an `Arc`.

use std::collections::HashMap;

use serde::Serialize;

use crate::geometry::{Iso3, Real, Vec3};
use crate::robot::error::RobotError;

/// Joint kinds the kinematics handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

/// Position, velocity and effort limits (radians or metres; per second; N or N m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Limits {
    pub lower: Real,
    pub upper: Real,
    pub velocity: Real,
    pub effort: Real,
}

/// A joint: `parent_from_joint` is its origin in the parent link; motion is about/along `axis`
/// (unit, joint frame).
#[derive(Debug, Clone, Serialize)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    #[serde(skip)]
    pub parent_from_joint: Iso3,
    pub axis: [Real; 3],
    pub limits: Limits,
}

/// Collision geometry in the link frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    Box {
        size_m: [Real; 3],
    },
    Cylinder {
        radius_m: Real,
        length_m: Real,
    },
    Sphere {
        radius_m: Real,
    },
    /// A triangle mesh (vertices in metres, scaled), used as its convex hull.
    Mesh {
        source: String,
        vertices: usize,
    },
}

/// One collision shape of a link.
#[derive(Debug, Clone, Serialize)]
pub struct Collision {
    #[serde(skip)]
    pub link_from_shape: Iso3,
    pub shape: Shape,
    /// Mesh vertices (link frame after `link_from_shape` is applied by the user), if a mesh.
    #[serde(skip)]
    pub mesh_vertices: Vec<[f32; 3]>,
}

/// A link.
#[derive(Debug, Clone, Serialize)]
pub struct Link {
    pub name: String,
    /// The joint whose child this link is (`None` for the root).
    pub parent_joint: Option<usize>,
    pub collisions: Vec<Collision>,
}

/// An immutable robot model.
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub name: String,
    /// SHA-256 of the URDF text, hex: the model's id.
    pub id: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    link_index: HashMap<String, usize>,
    joint_index: HashMap<String, usize>,
}

/// A serial chain between two links: every joint from `base` down to `tip`.
#[derive(Debug, Clone, Serialize)]
pub struct Chain {
    pub base: String,
    pub tip: String,
    /// Joint indices from base to tip (fixed ones included).
    pub joints: Vec<usize>,
    /// The movable joints among them, in order.
    pub active: Vec<usize>,
}

impl RobotModel {
    /// Builds the model from parts (see `urdf::model_from_urdf`).
    pub(crate) fn new(name: String, id: String, links: Vec<Link>, joints: Vec<Joint>) -> Self {
        let link_index = links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.clone(), i))
            .collect();
        let joint_index = joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.clone(), i))
            .collect();
        RobotModel {
            name,
            id,
            links,
            joints,
            link_index,
            joint_index,
        }
    }

    /// Index of a link by name.
    pub fn link(&self, name: &str) -> Option<usize> {
        self.link_index.get(name).copied()
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joint_index.get(name).copied()
    }

    /// The serial chain from `base` to `tip`.
    ///
    /// # Errors
    /// A missing link or a tip that is not below the base.
    pub fn chain(&self, base: &str, tip: &str) -> Result<Chain, RobotError> {
        self.chain_inner(base, tip)
    }

    /// The child link of joint `j` and every link below it (the links an arm joint moves).
    pub fn links_below(&self, j: usize) -> Vec<usize> {
        let mut links = vec![self.joints[j].child];
        let mut k = 0;
        while k < links.len() {
            let l = links[k];
            for jt in &self.joints {
                if jt.parent == l {
                    links.push(jt.child);
                }
            }
            k += 1;
        }
        links
    }

    fn chain_inner(&self, base: &str, tip: &str) -> Result<Chain, RobotError> {
        let b = self
            .link(base)
            .ok_or_else(|| RobotError::MissingLink(base.into()))?;
        let mut cur = self
            .link(tip)
            .ok_or_else(|| RobotError::MissingLink(tip.into()))?;
        let mut joints = Vec::new();
        while cur != b {
            let Some(j) = self.links[cur].parent_joint else {
                return Err(RobotError::NoChain {
                    base: base.into(),
                    tip: tip.into(),
                });
            };
            joints.push(j);
            cur = self.joints[j].parent;
        }
        joints.reverse();
        let active = joints
            .iter()
            .copied()
            .filter(|&j| self.joints[j].kind != JointKind::Fixed)
            .collect();
        Ok(Chain {
            base: base.into(),
            tip: tip.into(),
            joints,
            active,
        })
    }

    /// Axis of a joint as a vector.
    pub fn axis(&self, j: usize) -> Vec3 {
        Vec3::from(self.joints[j].axis)
    }
}

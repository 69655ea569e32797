//! Errors of the robot model: URDF loading, chain extraction, kinematics.

/// A problem with a robot description or a kinematics request.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RobotError {
    #[error("malformed URDF: {0}")]
    MalformedUrdf(String),
    #[error("URDF has no link named {0:?}")]
    MissingLink(String),
    #[error("link {link:?} has {count} parent joints; a robot must be a tree")]
    NotATree { link: String, count: usize },
    #[error("no serial chain from {base:?} to {tip:?}: {tip:?} is not below {base:?}")]
    NoChain { base: String, tip: String },
    #[error("joint {joint:?}: {message}")]
    BadJoint { joint: String, message: String },
    #[error("mesh {0:?} cannot be resolved: not embedded and no mesh directory given")]
    UnresolvedMesh(String),
    #[error("expected {expected} joint values, got {got}")]
    WrongJointCount { expected: usize, got: usize },
    #[error("joint value {index} is not finite")]
    NonFiniteJoint { index: usize },
    #[error("unknown arm {0:?}: expected left or right")]
    UnknownArm(String),
    #[error(
        "IK did not converge in {iterations} iterations ({elapsed_us} us): residual {residual_m:.3e} m, {residual_rad:.3e} rad"
    )]
    IkNotConverged {
        iterations: usize,
        elapsed_us: u64,
        residual_m: f64,
        residual_rad: f64,
    },
}

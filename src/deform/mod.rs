//! Deformation: spread the avatar feature-point displacements over the face mesh.
//!
//! Geometry layer: pure and deterministic. [`cluster::cluster`] (feature-point clusters and
//! weights, paper §3.2/§4.1) and [`Lbs::new`] run once at set-up and may allocate;
//! [`Lbs::deform_into`] / [`Lbs::deform_mask_into`] (paper Eq. 5) run per frame with no
//! allocation, no lock and no system call.

pub mod cluster;
pub mod lbs;
pub mod lids;
pub mod metrics;
pub mod parts;

pub use crate::retarget::LengthMismatch;
pub use cluster::{
    cluster, with_eye_sockets, with_lid_followers, with_skirt, ClusterError, ClusterInput,
    ClusterOptions, ClusterVariant, ClusterWeights, Falloff, RegionReach, WeightsError,
    FIRST_ORDER_MAX,
};
pub use lbs::{Lbs, LbsError, MaskBlend, MaskOffsets, WEIGHT_ONE};
pub use lids::{LidEye, LidStop};
pub use parts::{
    follow, lid_turns, with_jaw, Followers, JawError, JawHinge, JawInput, LidTurn, EYE_SOCKET_DEPTH,
};

//! Learned face geometry: the BlazeFace detector and the 468-point face mesh, run on the gray
//! image through [`crate::pipeline::dnn`].

pub mod blazeface;
pub mod mesh;
pub mod warp;

pub use blazeface::{Detection, SearchConfig, search};
pub use mesh::{FaceMesh, mesh_for};
pub use warp::Window;

//! 3D reconstruction: triangle meshes and (to come) the KinectFusion-style fusion of the booth's
//! depth-scan clips into a face scan (thesis 5.3).

pub mod mesh;
pub mod mesh_io;

//! 3D reconstruction: triangle meshes and their files, and (to come) the KinectFusion-style
//! fusion of the booth's depth-scan clips into a face scan (thesis 5.3); the geometric queries
//! the scan review needs (a BVH for picking and closest points) and the import of meshes
//! made elsewhere as scans.

pub mod bvh;
pub mod compare;
pub mod import;
pub mod mesh;
pub mod mesh_io;
pub mod shapes;

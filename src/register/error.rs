//! Errors of the spectral registration, naming the vertex, edge, file or stage at fault.

use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum RegisterError {
    #[error("the mesh has no triangles")]
    NoTriangles,
    #[error(transparent)]
    Mesh(#[from] crate::recon::mesh::MeshError),
    #[error(
        "vertex {index} belongs to no triangle of positive area: its lumped mass (eq. 6.9) is \
         zero and the eigenproblem (eq. 6.7) is singular; remove unreferenced vertices first"
    )]
    IsolatedVertex { index: usize },
    #[error(
        "edge ({a}, {b}) is shared by {triangles} triangles: the cotangent formula (eq. 6.8) \
         needs a manifold mesh (at most two triangles per edge)"
    )]
    NonManifoldEdge { a: u32, b: u32, triangles: usize },
    #[error("asked for {requested} manifold harmonics but the mesh has only {vertices} vertices")]
    TooManyHarmonics { requested: usize, vertices: usize },
    #[error("the LDLᵀ factorisation of Q − σD failed at shift σ = {shift}: {reason}")]
    Factorisation { shift: f64, reason: String },
    #[error(
        "the band at shift σ = {shift} stayed incomplete: {found} eigenvalues found below \
         τ = {edge}, the inertia of Q − τD counts {expected}"
    )]
    SpectrumIncomplete {
        shift: f64,
        edge: f64,
        found: usize,
        expected: usize,
    },
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
}

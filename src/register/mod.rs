//! Spectral nonrigid registration of face scans to a template (thesis chapter 6), one
//! operator per file with the thesis' names:
//!
//! - [`laplacian`]: the cotangent stiffness Q (eq. 6.8) and barycentric lumped mass D (6.9);
//! - [`shift_invert`]: sparse LDLᵀ of −Q − σD, the shift-invert operator (5.23), inertia;
//! - [`harmonics`]: manifold harmonics (6.7) band by band (Algorithm 2), MHT (6.10, 6.11);
//! - [`mpu`]: the implicit surface of a scan by multilevel partition of unity (6.3–6.6);
//! - [`rigid`]: the initial similarity from 3D landmarks (6.2.1).

pub mod cache;
pub mod error;
pub mod harmonics;
pub mod laplacian;
pub mod lbfgs;
pub mod mpu;
pub mod nonrigid;
pub mod pipeline;
pub mod rigid;
pub mod shift_invert;

pub use error::RegisterError;

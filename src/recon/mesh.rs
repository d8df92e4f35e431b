//! The triangle mesh shared by fusion (thesis 5.3), the scan viewer and the spectral
//! registration (thesis ch. 6): indexed triangles over vertex positions in millimetres.
//!
//! Positions are kept in `f64` in memory so that distances and the cotangent operators of
//! chapter 6 are not limited by single precision (a face 600 mm from the sensor has an `f32`
//! spacing of 6e-5 mm); files and the GPU use `f32`.

use thiserror::Error;

/// An indexed triangle mesh. Counter-clockwise triangles seen from outside the surface.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, millimetres.
    pub positions: Vec<[f64; 3]>,
    /// Per-vertex colours (sRGB), one per position when present.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Triangles as indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
}

/// Why a mesh cannot be used, naming the element at fault.
#[derive(Debug, Error, PartialEq)]
pub enum MeshError {
    #[error("vertex {index} has a non-finite coordinate")]
    NonFiniteVertex { index: usize },
    #[error("triangle {triangle} refers to vertex {vertex}, but the mesh has {count} vertices")]
    IndexOutOfRange {
        triangle: usize,
        vertex: u32,
        count: usize,
    },
    #[error("the mesh has {positions} vertices but {colors} vertex colours")]
    ColorCount { positions: usize, colors: usize },
}

impl Mesh {
    /// Checks what every consumer relies on: finite positions, indices in range and one colour
    /// per vertex. Geometric degeneracies (zero-area faces, non-manifold edges) are left to the
    /// operators that care about them.
    pub fn validate(&self) -> Result<(), MeshError> {
        if let Some(index) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFiniteVertex { index });
        }
        if let Some(colors) = &self.colors {
            if colors.len() != self.positions.len() {
                return Err(MeshError::ColorCount {
                    positions: self.positions.len(),
                    colors: colors.len(),
                });
            }
        }
        let count = self.positions.len();
        for (triangle, t) in self.triangles.iter().enumerate() {
            if let Some(&vertex) = t.iter().find(|&&v| v as usize >= count) {
                return Err(MeshError::IndexOutOfRange {
                    triangle,
                    vertex,
                    count,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triangle() -> Mesh {
        Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            colors: None,
            triangles: vec![[0, 1, 2]],
        }
    }

    #[test]
    fn validate_names_the_element_at_fault() {
        assert_eq!(triangle().validate(), Ok(()));
        let mut m = triangle();
        m.triangles.push([0, 1, 3]);
        assert_eq!(
            m.validate(),
            Err(MeshError::IndexOutOfRange {
                triangle: 1,
                vertex: 3,
                count: 3
            })
        );
        let mut m = triangle();
        m.positions[2][1] = f64::NAN;
        assert_eq!(m.validate(), Err(MeshError::NonFiniteVertex { index: 2 }));
        let mut m = triangle();
        m.colors = Some(vec![[0, 0, 0]]);
        assert_eq!(
            m.validate(),
            Err(MeshError::ColorCount {
                positions: 3,
                colors: 1
            })
        );
    }
}

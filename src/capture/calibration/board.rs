//! The printed chessboard: its inner corners (where four squares meet) and the square length.

use super::CalibrationError;

/// A chessboard of `cols × rows` inner corners (OpenCV's `patternSize`), squares of
/// `square_mm` millimetres. Corner `k` is at row `k / cols`, column `k % cols`; its board
/// coordinates are `(column · square, row · square, 0)` in millimetres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Board {
    pub cols: usize,
    pub rows: usize,
    pub square_mm: f64,
}

impl Board {
    pub fn new(cols: usize, rows: usize, square_mm: f64) -> Result<Self, CalibrationError> {
        if cols < 2 || rows < 2 || cols > 64 || rows > 64 {
            return Err(CalibrationError::InvalidBoard(format!(
                "{cols}×{rows} inner corners (each between 2 and 64 expected)"
            )));
        }
        if !(square_mm.is_finite() && square_mm > 0.0) {
            return Err(CalibrationError::InvalidBoard(format!(
                "square length {square_mm} mm (positive expected)"
            )));
        }
        Ok(Board {
            cols,
            rows,
            square_mm,
        })
    }

    /// Parses `COLSxROWS` (e.g. `9x6`).
    pub fn parse(pattern: &str, square_mm: f64) -> Result<Self, CalibrationError> {
        let bad = || {
            CalibrationError::InvalidBoard(format!(
                "board '{pattern}': expected COLSxROWS inner corners, e.g. 9x6"
            ))
        };
        let (c, r) = pattern.split_once(['x', 'X', '×']).ok_or_else(bad)?;
        let cols = c.trim().parse().map_err(|_| bad())?;
        let rows = r.trim().parse().map_err(|_| bad())?;
        Board::new(cols, rows, square_mm)
    }

    pub fn corner_count(&self) -> usize {
        self.cols * self.rows
    }

    /// Board coordinates (mm, z = 0) of every inner corner, row by row.
    pub fn object_points(&self) -> Vec<nalgebra::Point3<f64>> {
        (0..self.rows)
            .flat_map(|r| {
                (0..self.cols).map(move |c| {
                    nalgebra::Point3::new(c as f64 * self.square_mm, r as f64 * self.square_mm, 0.0)
                })
            })
            .collect()
    }
}

//! The checkerboard target: its inner-corner grid, square size, and the board frame in which
//! corner positions are given.
//!
//! Board frame: origin at inner corner (0, 0); x along the columns, y along the rows, z into the
//! board (right-handed, so a board facing the camera has z pointing away from it); millimetres.
//! Corner `(col, row)` has index `row * cols + col` (row-major from corner 0).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// A printed checkerboard, described by its inner corners (where four squares meet).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoardSpec {
    /// Inner corners per row (along the board's x axis).
    pub cols: u32,
    /// Inner corners per column (along the board's y axis).
    pub rows: u32,
    /// Side of one square in millimetres.
    pub square_mm: f64,
}

/// A board description string that cannot be parsed or a board that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardSpecError {
    /// The text is not of the form `COLSxROWS@SIZEmm`.
    #[error("board {0:?} is not of the form COLSxROWS@SIZEmm, e.g. 13x9@10mm")]
    Syntax(String),
    /// A board needs at least 3×3 inner corners and a positive finite square size.
    #[error("board {cols}x{rows} with {square_mm} mm squares is not usable: {reason}")]
    Invalid {
        /// Inner corners per row.
        cols: u32,
        /// Inner corners per column.
        rows: u32,
        /// Square size.
        square_mm: f64,
        /// What is wrong.
        reason: &'static str,
    },
}

impl BoardSpec {
    /// Builds and validates a board.
    pub fn new(cols: u32, rows: u32, square_mm: f64) -> Result<Self, BoardSpecError> {
        let b = Self {
            cols,
            rows,
            square_mm,
        };
        b.validate()?;
        Ok(b)
    }

    /// Checks the corner counts (3..=64 each) and the square size (finite, > 0).
    pub fn validate(&self) -> Result<(), BoardSpecError> {
        let invalid = |reason| BoardSpecError::Invalid {
            cols: self.cols,
            rows: self.rows,
            square_mm: self.square_mm,
            reason,
        };
        if !(3..=64).contains(&self.cols) || !(3..=64).contains(&self.rows) {
            return Err(invalid("inner corner counts must be in 3..=64"));
        }
        if !(self.square_mm.is_finite() && self.square_mm > 0.0) {
            return Err(invalid("square size must be positive and finite"));
        }
        Ok(())
    }

    /// Number of inner corners.
    pub fn corner_count(&self) -> usize {
        (self.cols * self.rows) as usize
    }

    /// Position of corner `(col, row)` in the board frame (mm, z = 0).
    pub fn corner_in_board(&self, col: u32, row: u32) -> Point3<f64> {
        Point3::new(
            f64::from(col) * self.square_mm,
            f64::from(row) * self.square_mm,
            0.0,
        )
    }

    /// All corners in the board frame, row-major.
    pub fn corners_in_board(&self) -> Vec<Point3<f64>> {
        (0..self.rows)
            .flat_map(|r| (0..self.cols).map(move |c| self.corner_in_board(c, r)))
            .collect()
    }

    /// True when a 180° turn of the board cannot be told apart from the board itself: the
    /// squares diagonally outside corner 0 and the last corner have the same colour, which
    /// happens exactly when `cols + rows` is even (e.g. 13×9; not 9×6).
    pub fn is_symmetric_under_half_turn(&self) -> bool {
        (self.cols + self.rows).is_multiple_of(2)
    }
}

impl FromStr for BoardSpec {
    type Err = BoardSpecError;

    /// Parses `COLSxROWS@SIZEmm` (e.g. `13x9@10mm`, `9x6@25mm`; `mm` optional).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || BoardSpecError::Syntax(s.to_owned());
        let t = s.trim();
        let (grid, size) = t.split_once('@').ok_or_else(syntax)?;
        let (c, r) = grid.split_once(['x', 'X', '×']).ok_or_else(syntax)?;
        let cols: u32 = c.trim().parse().map_err(|_| syntax())?;
        let rows: u32 = r.trim().parse().map_err(|_| syntax())?;
        let size = size.trim();
        let size = size.strip_suffix("mm").unwrap_or(size).trim();
        let square_mm: f64 = size.parse().map_err(|_| syntax())?;
        Self::new(cols, rows, square_mm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_board_strings() {
        let b: BoardSpec = "13x9@10mm".parse().unwrap();
        assert_eq!((b.cols, b.rows, b.square_mm), (13, 9, 10.0));
        let b: BoardSpec = "9X6@25.5".parse().unwrap();
        assert_eq!((b.cols, b.rows, b.square_mm), (9, 6, 25.5));
        assert!("13x9".parse::<BoardSpec>().is_err());
        assert!("2x9@10mm".parse::<BoardSpec>().is_err());
        assert!("13x9@-1mm".parse::<BoardSpec>().is_err());
        assert!("13x9@NaNmm".parse::<BoardSpec>().is_err());
    }

    #[test]
    fn corners_are_row_major() {
        let b = BoardSpec::new(4, 3, 10.0).unwrap();
        let c = b.corners_in_board();
        assert_eq!(c.len(), 12);
        assert_eq!(c[1], Point3::new(10.0, 0.0, 0.0));
        assert_eq!(c[4], Point3::new(0.0, 10.0, 0.0));
        assert!(b.is_symmetric_under_half_turn() == (7 % 2 == 0));
        assert!(
            BoardSpec::new(13, 9, 10.0)
                .unwrap()
                .is_symmetric_under_half_turn()
        );
        assert!(
            !BoardSpec::new(9, 6, 10.0)
                .unwrap()
                .is_symmetric_under_half_turn()
        );
    }
}

//! The cursor over the scene image: along x, then y, then z by 2-way MI (NOIR), or continuously
//! in the image plane and then z (NOIR 2.0). Positions are fractions in [0, 1].

use noir_protocol::stimulus::{CursorAxis, CursorPosition};

/// The cursor's state; every move is clamped to the workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cursor {
    pub position: CursorPosition,
    pub axis: CursorAxis,
}

impl Cursor {
    /// Start at `position` (the server's, or later the learned prediction), moving along `axis`.
    pub fn new(position: CursorPosition, axis: CursorAxis) -> Self {
        Self {
            position: clamp(position),
            axis,
        }
    }

    /// Move by (dx, dy, dz), keeping only the components the current axis allows.
    pub fn step(&mut self, dx: f64, dy: f64, dz: f64) {
        let (dx, dy, dz) = match self.axis {
            CursorAxis::X => (dx, 0.0, 0.0),
            CursorAxis::Y => (0.0, dy, 0.0),
            CursorAxis::Z => (0.0, 0.0, dz),
            CursorAxis::Xy => (dx, dy, 0.0),
        };
        let p = self.position;
        self.position = clamp(CursorPosition {
            x: p.x + finite_or_zero(dx),
            y: p.y + finite_or_zero(dy),
            z: p.z + finite_or_zero(dz),
        });
    }

    /// A 2-way MI decision along the current axis: `positive` is right / down / up.
    pub fn step_two_way(&mut self, positive: bool, step: f64) {
        let d = if positive { step } else { -step };
        self.step(d, d, d);
    }

    /// The next axis (x → y → z, or xy → z); `false` when z is done.
    pub fn next_axis(&mut self) -> bool {
        match self.axis {
            CursorAxis::X => self.axis = CursorAxis::Y,
            CursorAxis::Y | CursorAxis::Xy => self.axis = CursorAxis::Z,
            CursorAxis::Z => return false,
        }
        true
    }
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

fn clamp(p: CursorPosition) -> CursorPosition {
    let c = |v: f64| {
        if v.is_finite() {
            v.clamp(0.0, 1.0)
        } else {
            0.5
        }
    };
    CursorPosition {
        x: c(p.x),
        y: c(p.y),
        z: c(p.z),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64, z: f64) -> CursorPosition {
        CursorPosition { x, y, z }
    }

    #[test]
    fn sequential_axes_move_one_component() {
        let mut c = Cursor::new(at(0.5, 0.5, 0.0), CursorAxis::X);
        c.step_two_way(true, 0.1);
        assert_eq!(c.position, at(0.6, 0.5, 0.0));
        assert!(c.next_axis());
        c.step_two_way(false, 0.2);
        assert!((c.position.y - 0.3).abs() < 1e-12 && c.position.x == 0.6);
        assert!(c.next_axis());
        c.step(1.0, 1.0, 5.0);
        assert_eq!(c.position.z, 1.0, "clamped");
        assert!(!c.next_axis());
    }

    #[test]
    fn continuous_mode_moves_in_the_plane_and_ignores_nan() {
        let mut c = Cursor::new(at(0.1, 0.9, 0.3), CursorAxis::Xy);
        c.step(-0.5, 0.05, 0.4);
        assert!((c.position.x - 0.0).abs() < 1e-12);
        assert!((c.position.y - 0.95).abs() < 1e-12);
        assert_eq!(c.position.z, 0.3);
        c.step(f64::NAN, 0.0, 0.0);
        assert_eq!(c.position.x, 0.0);
    }
}

//! The cursor over the scene image: along x, then y, then z by 2-way MI (NOIR), or continuously
//! in the image plane and then z (NOIR 2.0). Positions are fractions in [0, 1].

use noir_protocol::stimulus::{CursorAxis, CursorPosition, MiCue};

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

/// Where each MI class moves the cursor in the image plane (NOIR 2.0), as (dx, dy) with y down
/// the image: left hand -x, right hand +x, legs +y, rest -y.
pub fn plane_direction(cue: MiCue) -> (f64, f64) {
    match cue {
        MiCue::Left => (-1.0, 0.0),
        MiCue::Right => (1.0, 0.0),
        MiCue::Legs => (0.0, 1.0),
        MiCue::Rest => (0.0, -1.0),
    }
}

/// One planar step from 4-class MI probabilities: `step` times the expected direction (the
/// probability-weighted sum of [`plane_direction`]), so the cursor moves in proportion to the
/// decoder's confidence: a sure decision moves `step`, an undecided one (equal probabilities)
/// not at all. Non-finite or negative probabilities count as 0; the result is never longer
/// than `step`.
pub fn plane_step(probabilities: &[(MiCue, f64)], step: f64) -> (f64, f64) {
    let (mut dx, mut dy, mut total) = (0.0, 0.0, 0.0);
    for &(cue, p) in probabilities {
        let p = if p.is_finite() { p.max(0.0) } else { 0.0 };
        let (ux, uy) = plane_direction(cue);
        dx += p * ux;
        dy += p * uy;
        total += p;
    }
    if total <= 0.0 || !step.is_finite() {
        return (0.0, 0.0);
    }
    // Probabilities that do not sum to 1 (a subset of the classes) are taken as their share.
    (step * dx / total, step * dy / total)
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
    fn a_planar_step_is_the_expected_direction() {
        let close =
            |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12;
        // Sure: the full step along the class's direction.
        assert!(close(plane_step(&[(MiCue::Right, 1.0)], 0.02), (0.02, 0.0)));
        assert!(close(plane_step(&[(MiCue::Legs, 1.0)], 0.02), (0.0, 0.02)));
        // Confident right, the rest spread evenly: right, shortened, no drift in y.
        let p = [
            (MiCue::Left, 0.1),
            (MiCue::Right, 0.7),
            (MiCue::Legs, 0.1),
            (MiCue::Rest, 0.1),
        ];
        assert!(close(plane_step(&p, 0.02), (0.012, 0.0)));
        // Between rest and left: up and to the left.
        let p = [(MiCue::Left, 0.5), (MiCue::Rest, 0.5)];
        assert!(close(plane_step(&p, 0.1), (-0.05, -0.05)));
        // Undecided, empty or broken: no move.
        let even = MiCue::ALL.map(|c| (c, 0.25));
        assert!(close(plane_step(&even, 0.02), (0.0, 0.0)));
        assert_eq!(plane_step(&[], 0.02), (0.0, 0.0));
        assert_eq!(plane_step(&[(MiCue::Left, f64::NAN)], 0.02), (0.0, 0.0));
        // Never longer than the step.
        let (dx, dy) = plane_step(&[(MiCue::Left, 3.0), (MiCue::Legs, 1.0)], 0.02);
        assert!(dx.hypot(dy) <= 0.02 + 1e-12);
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

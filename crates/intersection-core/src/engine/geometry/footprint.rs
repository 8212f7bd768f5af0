//! Vehicle footprints: oriented rectangles and their overlap tests, shared by the conflict-area
//! computation, the classification and the simulator's collision check.

use super::path::Vec2;

/// Whether two oriented rectangles overlap (separating-axis test).
pub fn rects_overlap(
    (ca, ha, la, wa): (Vec2, f64, f64, f64),
    (cb, hb, lb, wb): (Vec2, f64, f64, f64),
) -> bool {
    let ua = Vec2::from_heading(ha);
    let ub = Vec2::from_heading(hb);
    let axes = [ua, ua.left(), ub, ub.left()];
    let d = cb.minus(ca);
    for axis in axes {
        let ra = 0.5 * la * ua.dot(axis).abs() + 0.5 * wa * ua.left().dot(axis).abs();
        let rb = 0.5 * lb * ub.dot(axis).abs() + 0.5 * wb * ub.left().dot(axis).abs();
        if d.dot(axis).abs() > ra + rb {
            return false;
        }
    }
    true
}

use crate::config::Rgb;

/// Channel value of a [0, 1] intensity: `⌊255 · x + 0.5⌋` (round half up).
#[inline]
pub fn unit_to_u8(x: f64) -> u8 {
    // `as` saturates (and maps NaN to 0): the same as floor + clamp for every input, without a libm call.
    (x * 255.0 + 0.5) as u8
}

/// HSV (hue in degrees, S = V = 1) → RGB, as the lane-direction layer uses it (§3.1.1: "we use a
/// direction of each straight line segment as a hue value in HSV color space, with saturation and
/// value set to maximum"; 0° red, 120° green, 240° blue). Any finite hue is wrapped into [0°, 360°).
/// Channels round half up: hue 90° → (128, 255, 0), 180° → (0, 255, 255), 270° → (128, 0, 255).
pub fn hue_to_rgb(hue_deg: f64) -> Rgb {
    // Relative directions lie in (−360°, 360°): one conditional add avoids fmod on the hot path.
    let mut h = if (0.0..360.0).contains(&hue_deg) {
        hue_deg
    } else if (-360.0..0.0).contains(&hue_deg) {
        hue_deg + 360.0
    } else {
        hue_deg.rem_euclid(360.0)
    };
    if h.is_nan() || h >= 360.0 {
        // rem_euclid can return 360.0 for tiny negative inputs; NaN also lands here.
        h = 0.0;
    }
    let h6 = h / 60.0;
    let sector = h6 as u32; // h6 ≥ 0: truncation = floor
    let f = h6 - sector as f64;
    let (r, g, b) = match sector {
        0 => (1.0, f, 0.0),
        1 => (1.0 - f, 1.0, 0.0),
        2 => (0.0, 1.0, f),
        3 => (0.0, 1.0 - f, 1.0),
        4 => (f, 0.0, 1.0),
        _ => (1.0, 0.0, 1.0 - f),
    };
    [unit_to_u8(r), unit_to_u8(g), unit_to_u8(b)]
}

/// The hue of a segment of world direction `segment_angle` seen by an actor of world heading `heading`
/// (both radians): the direction angle in the actor frame (counter-clockwise positive), in degrees, in
/// [0°, 360°). A lane parallel to the actor has hue 0° (red), an opposite lane 180° (cyan), a lane
/// crossing from right to left 90°, from left to right 270°.
#[inline]
pub fn relative_hue(segment_angle: f64, heading: f64) -> f64 {
    let d = (segment_angle - heading).to_degrees();
    if (0.0..360.0).contains(&d) {
        d
    } else if (-360.0..0.0).contains(&d) {
        let w = d + 360.0;
        if w < 360.0 { w } else { 0.0 }
    } else {
        d.rem_euclid(360.0)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn primaries_and_rounding() {
        assert_eq!(hue_to_rgb(0.0), [255, 0, 0]);
        assert_eq!(hue_to_rgb(120.0), [0, 255, 0]);
        assert_eq!(hue_to_rgb(240.0), [0, 0, 255]);
        assert_eq!(hue_to_rgb(180.0), [0, 255, 255]);
        assert_eq!(hue_to_rgb(90.0), [128, 255, 0]);
        assert_eq!(hue_to_rgb(270.0), [128, 0, 255]);
        assert_eq!(hue_to_rgb(360.0), [255, 0, 0]);
        assert_eq!(hue_to_rgb(-90.0), [128, 0, 255]);
        assert_eq!(hue_to_rgb(-1e-17), [255, 0, 0]);
        assert_eq!(hue_to_rgb(f64::NAN), [255, 0, 0]);
    }

    #[test]
    fn relative_hue_quadrants() {
        use std::f64::consts::{FRAC_PI_2, PI};
        assert!((relative_hue(0.3, 0.3)).abs() < 1e-9);
        assert!((relative_hue(0.3 + PI, 0.3) - 180.0).abs() < 1e-9);
        assert!((relative_hue(FRAC_PI_2, 0.0) - 90.0).abs() < 1e-12);
        assert!((relative_hue(-FRAC_PI_2, 0.0) - 270.0).abs() < 1e-12);
    }
}

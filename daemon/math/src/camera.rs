//! The camera model (spec §2): pinhole intrinsics with Brown–Conrady distortion, projection,
//! and iterative undistortion of measured pixels.

use nalgebra::{Matrix2, Point2, Point3, Vector2};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics from calibration. Lengths in one unit (cm here): `focal_length` and
/// `pixel_pitch` only matter through their ratio F/P.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub focal_length: f64,
    /// (Px, Py): size of one pixel.
    pub pixel_pitch: [f64; 2],
    /// (width, height) in pixels.
    pub resolution: [u32; 2],
    /// (u0, v0) in pixels.
    pub principal_point: [f64; 2],
}

/// Brown–Conrady coefficients (K1, K2, P1, P2), applied to normalised coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl Distortion {
    pub fn from_array(c: [f64; 4]) -> Self {
        Self {
            k1: c[0],
            k2: c[1],
            p1: c[2],
            p2: c[3],
        }
    }

    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    /// The distorted normalised point of an ideal one.
    pub fn apply(&self, x: &Vector2<f64>) -> Vector2<f64> {
        let (px, py) = (x.x, x.y);
        let r2 = px * px + py * py;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        Vector2::new(
            px * radial + 2.0 * self.p1 * px * py + self.p2 * (r2 + 2.0 * px * px),
            py * radial + self.p1 * (r2 + 2.0 * py * py) + 2.0 * self.p2 * px * py,
        )
    }

    /// ∂(distorted)/∂(ideal), for Newton's method and for mapping covariances.
    pub fn jacobian(&self, x: &Vector2<f64>) -> Matrix2<f64> {
        let (px, py) = (x.x, x.y);
        let r2 = px * px + py * py;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let dradial_dr2 = self.k1 + 2.0 * self.k2 * r2;
        Matrix2::new(
            radial + 2.0 * px * px * dradial_dr2 + 2.0 * self.p1 * py + 6.0 * self.p2 * px,
            2.0 * px * py * dradial_dr2 + 2.0 * self.p1 * px + 2.0 * self.p2 * py,
            2.0 * px * py * dradial_dr2 + 2.0 * self.p1 * px + 2.0 * self.p2 * py,
            radial + 2.0 * py * py * dradial_dr2 + 6.0 * self.p1 * py + 2.0 * self.p2 * px,
        )
    }

    /// The ideal normalised point whose distorted image is `xd`, by Newton's method
    /// (converges in a few steps for calibrated lenses; stops at 1e-14 or 30 steps).
    pub fn remove(&self, xd: &Vector2<f64>) -> Vector2<f64> {
        self.remove_from(xd, xd)
    }

    /// [`remove`](Self::remove) starting from `guess` instead of `xd`: a table of many
    /// neighbouring points (a renderer's per-pixel undistortion) starts each from its
    /// neighbour's solution and converges in one or two steps.
    pub fn remove_from(&self, xd: &Vector2<f64>, guess: &Vector2<f64>) -> Vector2<f64> {
        if self.is_zero() {
            return *xd;
        }
        let mut x = if guess.iter().all(|v| v.is_finite()) {
            *guess
        } else {
            *xd
        };
        for _ in 0..30 {
            let residual = self.apply(&x) - xd;
            if residual.norm_squared() < 1e-28 {
                break;
            }
            match self.jacobian(&x).try_inverse() {
                Some(inv) => x -= inv * residual,
                None => break,
            }
        }
        x
    }
}

/// A calibrated camera: intrinsics and distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

impl Camera {
    pub fn new(intrinsics: Intrinsics, distortion: Distortion) -> Self {
        Self {
            intrinsics,
            distortion,
        }
    }

    /// F/Px: pixels per normalised unit along u.
    pub fn fx(&self) -> f64 {
        self.intrinsics.focal_length / self.intrinsics.pixel_pitch[0]
    }

    /// F/Py: pixels per normalised unit along v.
    pub fn fy(&self) -> f64 {
        self.intrinsics.focal_length / self.intrinsics.pixel_pitch[1]
    }

    /// Pixel of an ideal (undistorted) normalised point, distortion applied.
    pub fn pixel_from_normalised(&self, x: &Vector2<f64>) -> Point2<f64> {
        let d = self.distortion.apply(x);
        let [u0, v0] = self.intrinsics.principal_point;
        Point2::new(u0 + self.fx() * d.x, v0 + self.fy() * d.y)
    }

    /// Ideal normalised point of a measured pixel, distortion removed.
    pub fn normalised_from_pixel(&self, uv: &Point2<f64>) -> Vector2<f64> {
        let [u0, v0] = self.intrinsics.principal_point;
        let xd = Vector2::new((uv.x - u0) / self.fx(), (uv.y - v0) / self.fy());
        self.distortion.remove(&xd)
    }

    /// Pixel where a camera-frame point is imaged (15.5 with distortion); `None` behind the
    /// camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > 1e-9).then(|| self.pixel_from_normalised(&Vector2::new(p.x / p.z, p.y / p.z)))
    }

    /// Whether a pixel lies inside the image, at least `margin` pixels from its border.
    pub fn in_image(&self, uv: &Point2<f64>, margin: f64) -> bool {
        let [w, h] = self.intrinsics.resolution;
        uv.x >= margin
            && uv.y >= margin
            && uv.x <= w as f64 - 1.0 - margin
            && uv.y <= h as f64 - 1.0 - margin
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(distortion: [f64; 4]) -> Camera {
        Camera::new(
            Intrinsics {
                focal_length: 1.723,
                pixel_pitch: [0.006, 0.006],
                resolution: [128, 128],
                principal_point: [64.0, 64.0],
            },
            Distortion::from_array(distortion),
        )
    }

    #[test]
    fn pinhole_projection_matches_15_5() {
        let c = camera([0.0; 4]);
        let uv = c.project(&Point3::new(5.0, -5.0, 30.0)).unwrap();
        let f = 1.723 / 0.006;
        assert!((uv.x - (64.0 + f * 5.0 / 30.0)).abs() < 1e-12);
        assert!((uv.y - (64.0 - f * 5.0 / 30.0)).abs() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn undistortion_inverts_distortion() {
        for coeffs in [
            [-0.3, 0.1, 0.001, -0.002],
            [0.2, -0.05, -0.003, 0.002],
            [-0.1, 0.0, 0.0, 0.0],
        ] {
            let c = camera(coeffs);
            for i in -10..=10 {
                for j in -10..=10 {
                    let x = Vector2::new(i as f64 * 0.025, j as f64 * 0.025);
                    let uv = c.pixel_from_normalised(&x);
                    let back = c.normalised_from_pixel(&uv);
                    assert!((back - x).norm() < 1e-12, "{coeffs:?} {x} -> {back}");
                }
            }
        }
    }

    /// Started from a neighbour's solution (or a non-finite guess, which falls back to the
    /// distorted point) the undistortion finds the same point.
    #[test]
    fn undistortion_from_a_guess_finds_the_same_point() {
        let d = Distortion::from_array([-0.28, 0.09, 0.001, -0.002]);
        for i in -10..=10 {
            let xd = Vector2::new(i as f64 * 0.03, 0.2);
            let from_xd = d.remove(&xd);
            let near = from_xd + Vector2::new(2e-3, -1e-3);
            for guess in [near, Vector2::new(f64::NAN, 0.0)] {
                let x = d.remove_from(&xd, &guess);
                assert!(
                    (x - from_xd).norm() < 1e-13,
                    "{xd} from {guess}: {x} vs {from_xd}"
                );
                assert!((d.apply(&x) - xd).norm() < 1e-13);
            }
        }
    }

    #[test]
    fn distortion_jacobian_matches_finite_differences() {
        let d = Distortion::from_array([-0.3, 0.1, 0.002, -0.001]);
        let x = Vector2::new(0.12, -0.2);
        let h = 1e-7;
        let j = d.jacobian(&x);
        for k in 0..2 {
            let mut dx = Vector2::zeros();
            dx[k] = h;
            let numeric = (d.apply(&(x + dx)) - d.apply(&(x - dx))) / (2.0 * h);
            assert!((numeric - j.column(k)).norm() < 1e-7);
        }
    }

    #[test]
    fn image_border_check() {
        let c = camera([0.0; 4]);
        assert!(c.in_image(&Point2::new(0.0, 127.0), 0.0));
        assert!(!c.in_image(&Point2::new(-0.1, 5.0), 0.0));
        assert!(!c.in_image(&Point2::new(3.0, 5.0), 6.0));
    }
}

//! The rendered camera: what the eye-in-hand camera sees of the object's holes, as 8-bit
//! frames with ground truth, for the tracker's accuracy tests and the simulated camera source.
//!
//! Image formation, per frame:
//! - a lit background with a linear illumination gradient (precomputed once);
//! - each hole is the true perspective image of a circle lying in the object's surface, drawn
//!   only inside its bounding box: every pixel centre is undistorted (through a map computed
//!   once) and back-projected onto the hole's plane, and its signed distance to the circle's
//!   edge, converted to pixels with the analytic gradient, gives the pixel's coverage: the exact
//!   box-filter coverage of the locally straight edge, or, with blur, a Gaussian edge response
//!   of the combined blur and pixel variance. Holes are dark: they scale the illumination by
//!   `hole_albedo`, so the gradient shows inside them too;
//! - sensor noise: Gaussian, σ in grey levels, added to every pixel. The samples come from a
//!   table drawn once from the seed; each frame reads it at a fresh seeded offset, so frames are
//!   deterministic, spatially white, and no pixel repeats its previous value;
//! - lens distortion is the camera's Brown–Conrady model (holes are placed through it).
//!
//! Nothing is allocated per frame. Working in 1/16 grey levels keeps the anti-aliased edges'
//! sub-grey-level information until the final rounding.

use nalgebra::{Isometry3, Matrix2, Matrix3, Point2, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

use vservo_math::MAX_FEATURES;
use vservo_math::camera::Camera;
use vservo_math::circle::{Circle, image_of_circle};

/// Fixed-point scale of the internal grey levels.
const SUBLEVELS: f64 = 16.0;
/// Points sampled on each circle to bound its (distorted) image.
const BOUND_SAMPLES: usize = 48;
/// Standard deviations of the edge response beyond which a pixel counts as fully in or out
/// (Φ(−5) ≈ 3e-7).
const SATURATED_SIGMAS: f64 = 5.0;

/// How the scene looks: part of the cell description (`[sim.render]`).
pub use vservo_config::cell::{Plate, RenderConfig};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RenderError {
    #[error("at most {MAX_FEATURES} holes, got {0}")]
    TooManyHoles(usize),
    #[error("hole {index}: radius {radius} cm is not positive")]
    BadRadius { index: usize, radius: f64 },
    #[error("camera resolution {0}x{1} is empty")]
    EmptyImage(u32, u32),
    #[error("{field} = {value} is out of range")]
    BadConfig { field: &'static str, value: f64 },
    #[error("stride {stride} is smaller than the width {width}")]
    StrideTooSmall { stride: usize, width: usize },
    #[error(
        "frame buffer holds {len} bytes, a {width}x{height} frame with stride {stride} needs {needed}"
    )]
    BufferTooSmall {
        len: usize,
        needed: usize,
        width: usize,
        height: usize,
        stride: usize,
    },
}

/// Ground truth of one hole in one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HoleTruth {
    /// Drawn, not occluded, and its whole image lies inside the frame.
    pub visible: bool,
    /// Where the circle's centre projects (distorted pixels): the model point's image.
    pub centre_px: Point2<f64>,
    /// Centre of the image ellipse in undistorted pixels (`u0 + fx·x`): the centroid of the
    /// hole's ideal image, before distortion and pixel sampling.
    pub ellipse_centre_undistorted_px: Point2<f64>,
    /// Coverage-weighted centroid of the hole as drawn (distorted pixels, noise-free): what an
    /// ideal centroid measurement returns.
    pub rendered_centroid_px: Point2<f64>,
    /// Drawn area, px (sum of the coverages).
    pub area_px: f64,
}

/// Ground truth of one frame, in hole order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTruth {
    pub holes: [HoleTruth; MAX_FEATURES],
    pub len: usize,
    pub pose: Isometry3<f64>,
    /// Plate corners (distorted pixels) in the order (+x,+y), (+x,−y), (−x,−y), (−x,+y) of
    /// the object frame; `None` without a plate or when a corner is behind the camera.
    pub corners_px: Option<[Point2<f64>; 4]>,
}

/// The rendered camera. Construction does all the allocation.
pub struct Renderer {
    camera: Camera,
    holes: [Circle; MAX_FEATURES],
    len: usize,
    config: RenderConfig,
    width: usize,
    height: usize,
    /// Lit background, 1/16 grey levels.
    background: Vec<u16>,
    /// Ideal normalised coordinates of every pixel centre.
    undistorted: Vec<[f64; 2]>,
    /// ∂(x, y)/∂(u, v) at every pixel centre (the inverse distortion Jacobian times the
    /// pixel scale), transposed: it turns an edge gradient w.r.t. (x, y) into one w.r.t.
    /// (u, v). Made once, so that no frame inverts a 2×2 per pixel.
    gradient_to_pixels: Vec<Matrix2<f64>>,
    /// Noise samples, 1/16 grey levels.
    noise: Vec<i16>,
    rng_state: u64,
    /// This frame's image-to-plate map and the plate's edge band in plate units.
    plate_frame: Option<(Matrix3<f64>, f64)>,
}

impl Renderer {
    /// Checks what [`new`](Self::new) would refuse, without building its tables (a
    /// configuration loader validates with this; the tables cost a fraction of a second
    /// natively and many seconds in an emulated guest).
    pub fn check(
        camera: &Camera,
        holes: &[Circle],
        config: &RenderConfig,
    ) -> Result<(), RenderError> {
        if holes.len() > MAX_FEATURES {
            return Err(RenderError::TooManyHoles(holes.len()));
        }
        for (index, h) in holes.iter().enumerate() {
            if !(h.radius > 0.0 && h.radius.is_finite()) {
                return Err(RenderError::BadRadius {
                    index,
                    radius: h.radius,
                });
            }
        }
        let [w, h] = camera.intrinsics.resolution;
        if w == 0 || h == 0 {
            return Err(RenderError::EmptyImage(w, h));
        }
        let checks = [
            ("background_level", config.background_level, 0.0, 255.0),
            ("hole_albedo", config.hole_albedo, 0.0, 1.0),
            ("blur_sigma_px", config.blur_sigma_px, 0.0, 20.0),
            ("noise_sigma", config.noise_sigma, 0.0, 100.0),
            (
                "plate.brightness",
                config.plate.map_or(1.0, |p| p.brightness),
                0.0,
                4.0,
            ),
            (
                "illumination_gradient[0]",
                config.illumination_gradient[0],
                -1.9,
                1.9,
            ),
            (
                "illumination_gradient[1]",
                config.illumination_gradient[1],
                -1.9,
                1.9,
            ),
        ];
        for (field, value, lo, hi) in checks {
            if !(lo..=hi).contains(&value) {
                return Err(RenderError::BadConfig { field, value });
            }
        }
        Normal::new(0.0, config.noise_sigma * SUBLEVELS).map_err(|_| RenderError::BadConfig {
            field: "noise_sigma",
            value: config.noise_sigma,
        })?;
        Ok(())
    }

    pub fn new(
        camera: Camera,
        holes: &[Circle],
        config: RenderConfig,
    ) -> Result<Self, RenderError> {
        Self::check(&camera, holes, &config)?;
        let [w, h] = camera.intrinsics.resolution;
        let (width, height) = (w as usize, h as usize);
        let mut background = Vec::with_capacity(width * height);
        let mut undistorted = Vec::with_capacity(width * height);
        let mut gradient_to_pixels = Vec::with_capacity(width * height);
        let pixel_scale = Matrix2::new(1.0 / camera.fx(), 0.0, 0.0, 1.0 / camera.fy());
        let [u0, v0] = camera.intrinsics.principal_point;
        let [gu, gv] = config.illumination_gradient;
        for v in 0..height {
            // Each pixel's undistortion starts from its left neighbours' extrapolated (a
            // step or two of Newton's method instead of four or five).
            let mut left: [Option<Vector2<f64>>; 2] = [None, None];
            for u in 0..width {
                let light = 1.0
                    + gu * (u as f64 / (width - 1).max(1) as f64 - 0.5)
                    + gv * (v as f64 / (height - 1).max(1) as f64 - 0.5);
                let level = (config.background_level * light).clamp(0.0, 255.0);
                background.push((level * SUBLEVELS).round() as u16);
                let xd = Vector2::new((u as f64 - u0) / camera.fx(), (v as f64 - v0) / camera.fy());
                let guess = match left {
                    [Some(a), Some(b)] => 2.0 * a - b,
                    [Some(a), None] => a,
                    _ => xd,
                };
                let x = camera.distortion.remove_from(&xd, &guess);
                left = [Some(x), left[0]];
                undistorted.push([x.x, x.y]);
                let ideal_from_pixel = if camera.distortion.is_zero() {
                    pixel_scale
                } else {
                    camera
                        .distortion
                        .jacobian(&x)
                        .try_inverse()
                        .unwrap_or_else(Matrix2::identity)
                        * pixel_scale
                };
                gradient_to_pixels.push(ideal_from_pixel.transpose());
            }
        }
        // Enough samples that consecutive frames read far-apart parts of the table.
        let table = 4 * width * height;
        let mut rng = StdRng::seed_from_u64(config.seed);
        let normal = Normal::new(0.0, config.noise_sigma * SUBLEVELS).map_err(|_| {
            RenderError::BadConfig {
                field: "noise_sigma",
                value: config.noise_sigma,
            }
        })?;
        let noise = (0..table)
            .map(|_| {
                let n: f64 = normal.sample(&mut rng);
                n.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
            })
            .collect();
        let mut stored = [Circle::facing_z(nalgebra::Point3::origin(), 1.0); MAX_FEATURES];
        stored[..holes.len()].copy_from_slice(holes);
        Ok(Self {
            camera,
            holes: stored,
            len: holes.len(),
            config,
            width,
            height,
            background,
            undistorted,
            gradient_to_pixels,
            noise,
            rng_state: config.seed ^ 0x9E37_79B9_7F4A_7C15,
            plate_frame: None,
        })
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn holes(&self) -> &[Circle] {
        &self.holes[..self.len]
    }

    /// Bytes a frame with `stride` needs.
    pub fn frame_len(&self, stride: usize) -> usize {
        stride * (self.height - 1) + self.width
    }

    /// Renders the object at `object_in_camera` into `frame` (row `v` starts at `v·stride`).
    /// Holes whose entry in `occluded` is true are covered by something the colour of the
    /// background. Returns the ground truth of every hole.
    pub fn render(
        &mut self,
        object_in_camera: &Isometry3<f64>,
        occluded: &[bool],
        frame: &mut [u8],
        stride: usize,
    ) -> Result<FrameTruth, RenderError> {
        if stride < self.width {
            return Err(RenderError::StrideTooSmall {
                stride,
                width: self.width,
            });
        }
        let needed = self.frame_len(stride);
        if frame.len() < needed {
            return Err(RenderError::BufferTooSmall {
                len: frame.len(),
                needed,
                width: self.width,
                height: self.height,
                stride,
            });
        }
        let offset = self.next_noise_offset();
        self.draw_background(frame, stride, offset);
        let corners_px = self.draw_plate(object_in_camera, frame, stride, offset);
        let mut truth = FrameTruth {
            holes: [HoleTruth::default(); MAX_FEATURES],
            len: self.len,
            pose: *object_in_camera,
            corners_px,
        };
        for index in 0..self.len {
            let hidden = occluded.get(index).copied().unwrap_or(false);
            truth.holes[index] =
                self.draw_hole(object_in_camera, index, hidden, frame, stride, offset);
        }
        Ok(truth)
    }

    /// splitmix64: the per-frame noise offset.
    fn next_noise_offset(&mut self) -> usize {
        self.rng_state = self.rng_state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng_state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z % (self.noise.len() - self.width * self.height + 1) as u64) as usize
    }

    fn draw_background(&self, frame: &mut [u8], stride: usize, offset: usize) {
        let w = self.width;
        for v in 0..self.height {
            let out = &mut frame[v * stride..v * stride + w];
            let bg = &self.background[v * w..(v + 1) * w];
            let noise = &self.noise[offset + v * w..offset + (v + 1) * w];
            for ((o, &b), &n) in out.iter_mut().zip(bg).zip(noise) {
                *o = to_grey(b as i32 + n as i32);
            }
        }
    }

    fn draw_hole(
        &self,
        pose: &Isometry3<f64>,
        index: usize,
        hidden: bool,
        frame: &mut [u8],
        stride: usize,
        offset: usize,
    ) -> HoleTruth {
        let circle = &self.holes[index];
        let Some(image) = image_of_circle(pose, circle) else {
            return HoleTruth::default();
        };
        let cam = &self.camera;
        let [u0, v0] = cam.intrinsics.principal_point;
        let mut truth = HoleTruth {
            visible: false,
            centre_px: cam.pixel_from_normalised(&image.centre_projection),
            ellipse_centre_undistorted_px: Point2::new(
                u0 + cam.fx() * image.ellipse_centre.x,
                v0 + cam.fy() * image.ellipse_centre.y,
            ),
            ..HoleTruth::default()
        };
        // Bounding box of the distorted ellipse, padded by the edge response's reach.
        let n = pose.rotation * circle.normal;
        let helper = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = n.cross(&helper).normalize();
        let e2 = n.cross(&e1);
        let c = pose * circle.centre;
        let (mut lo, mut hi) = (Vector2::repeat(f64::MAX), Vector2::repeat(f64::MIN));
        let mut mean_radius = 0.0;
        let mut edge = [(Vector2::zeros(), 0usize); BOUND_SAMPLES];
        for (k, edge) in edge.iter_mut().enumerate() {
            let t = k as f64 / BOUND_SAMPLES as f64 * std::f64::consts::TAU;
            let p = c + circle.radius * (t.cos() * e1 + t.sin() * e2);
            let ideal = Vector2::new(p.x / p.z, p.y / p.z);
            let uv = cam.pixel_from_normalised(&ideal);
            *edge = (ideal, self.nearest_pixel(&uv));
            lo = lo.inf(&uv.coords);
            hi = hi.sup(&uv.coords);
            mean_radius += (uv - truth.centre_px).norm() / BOUND_SAMPLES as f64;
        }
        // A blurred disc's edge sits σ²/2R inside the blurred straight edge's (so that blur
        // keeps the area): the tangent-line profile alone would grow the hole by πσ².
        let edge_sigma = self.edge_sigma();
        let curvature_shift = edge_sigma * edge_sigma / (2.0 * mean_radius.max(1.0));
        let pad = 2.0 + 5.0 * edge_sigma.max(0.3);
        let (u_lo, v_lo) = ((lo.x - pad).floor(), (lo.y - pad).floor());
        let (u_hi, v_hi) = ((hi.x + pad).ceil(), (hi.y + pad).ceil());
        let inside = u_lo >= 0.0
            && v_lo >= 0.0
            && u_hi <= (self.width - 1) as f64
            && v_hi <= (self.height - 1) as f64;
        truth.visible = inside && !hidden;
        if hidden {
            return truth;
        }
        let clamp_u = |x: f64| x.clamp(0.0, (self.width - 1) as f64) as usize;
        let clamp_v = |x: f64| x.clamp(0.0, (self.height - 1) as f64) as usize;
        let (u_lo, u_hi, v_lo, v_hi) = (clamp_u(u_lo), clamp_u(u_hi), clamp_v(v_lo), clamp_v(v_hi));
        if u_lo >= u_hi || v_lo >= v_hi {
            truth.visible = false;
            return truth;
        }
        let m = image.image_to_plane;
        let r = circle.radius;
        let darkening = 1.0 - self.config.hole_albedo;
        // Plate units per pixel across the edge, at most (from the edge's own samples; 1.25
        // for the change of scale over the band): pixels farther than the response's reach
        // from the edge are 0 or 1 and skip the per-pixel edge geometry.
        let mut steepest = f64::MAX;
        for (ideal, p) in &edge {
            let g =
                ideal_gradient(&m, ideal.x, ideal.y).map(|(_, g)| self.gradient_to_pixels[*p] * g);
            steepest = steepest.min(g.map_or(f64::MAX, |g| g.norm()));
        }
        let reach_px = if edge_sigma > 0.0 {
            SATURATED_SIGMAS * edge_sigma + curvature_shift
        } else {
            1.0
        };
        let reach = 1.25 * reach_px / steepest.max(f64::MIN_POSITIVE);
        let band = [(r - reach).max(0.0).powi(2), (r + reach).powi(2)];
        let (mut sum, mut sum_u, mut sum_v) = (0.0, 0.0, 0.0);
        for v in v_lo..=v_hi {
            for u in u_lo..=u_hi {
                let p = v * self.width + u;
                let [x, y] = self.undistorted[p];
                let to_pixels = &self.gradient_to_pixels[p];
                let coverage =
                    hole_coverage(&m, r, band, x, y, edge_sigma, curvature_shift, to_pixels);
                if coverage <= 0.0 {
                    continue;
                }
                sum += coverage;
                sum_u += coverage * u as f64;
                sum_v += coverage * v as f64;
                let bg = self.background[p] as f64 * self.surface(p);
                let level = (bg * (1.0 - coverage * darkening)).round() as i32;
                let value = to_grey(level + self.noise[offset + p] as i32);
                let out = &mut frame[v * stride + u];
                // Overlapping holes: the darker wins, with the same noise sample.
                *out = (*out).min(value);
            }
        }
        truth.area_px = sum;
        if sum > 0.0 {
            truth.rendered_centroid_px = Point2::new(sum_u / sum, sum_v / sum);
        } else {
            truth.visible = false;
        }
        truth
    }

    /// Index of the pixel nearest to `uv`, clamped to the image.
    fn nearest_pixel(&self, uv: &Point2<f64>) -> usize {
        let u = uv.x.round().clamp(0.0, (self.width - 1) as f64) as usize;
        let v = uv.y.round().clamp(0.0, (self.height - 1) as f64) as usize;
        v * self.width + u
    }

    /// Brightness factor of the surface at a pixel: the plate's, blended at its edges.
    #[inline]
    fn surface(&self, p: usize) -> f64 {
        match (self.config.plate, self.plate_frame) {
            (Some(plate), Some((m, band))) => {
                let c = self.plate_coverage(&plate, &m, band, p);
                1.0 + c * (plate.brightness - 1.0)
            }
            _ => 1.0,
        }
    }

    /// Coverage of a pixel by the plate: 1 or 0 away from its edges, the edge response of the
    /// nearest edge near them (corner pixels take the nearer edge's).
    fn plate_coverage(&self, plate: &Plate, m: &Matrix3<f64>, band: f64, p: usize) -> f64 {
        let [x, y] = self.undistorted[p];
        let q = m * Vector3::new(x, y, 1.0);
        if q.z <= 0.0 {
            return 0.0;
        }
        let (a, b) = (q.x / q.z, q.y / q.z);
        let (da, db) = (plate.half_size[0] - a.abs(), plate.half_size[1] - b.abs());
        let nearest = da.min(db);
        if nearest > band {
            return 1.0;
        }
        if nearest < -band {
            return 0.0;
        }
        let iz2 = 1.0 / (q.z * q.z);
        // Gradient of the nearest edge's distance w.r.t. (x, y).
        let (row, sign) = if da < db {
            (0, a.signum())
        } else {
            (1, b.signum())
        };
        let coord = if row == 0 { q.x } else { q.y };
        let gx = -sign * (m[(row, 0)] * q.z - coord * m[(2, 0)]) * iz2;
        let gy = -sign * (m[(row, 1)] * q.z - coord * m[(2, 1)]) * iz2;
        let g = self.gradient_to_pixels[p] * Vector2::new(gx, gy);
        let norm = g.norm();
        if norm <= 0.0 {
            return if nearest > 0.0 { 1.0 } else { 0.0 };
        }
        let d = nearest / norm;
        let sigma = self.edge_sigma();
        if sigma > 0.0 {
            gaussian_cdf(d / sigma)
        } else {
            box_coverage(d, g.x.abs() / norm, g.y.abs() / norm)
        }
    }

    /// Draws the plate over its bounding box and returns its corners' pixels.
    fn draw_plate(
        &mut self,
        pose: &Isometry3<f64>,
        frame: &mut [u8],
        stride: usize,
        offset: usize,
    ) -> Option<[Point2<f64>; 4]> {
        self.plate_frame = None;
        let plate = self.config.plate?;
        let [hx, hy] = plate.half_size;
        let corners_o = [[hx, hy], [hx, -hy], [-hx, -hy], [-hx, hy]];
        let cam = self.camera;
        let mut corners = [Point2::origin(); 4];
        let (mut lo, mut hi) = (Vector2::repeat(f64::MAX), Vector2::repeat(f64::MIN));
        let mut far = 0.0f64;
        for (k, c) in corners_o.iter().enumerate() {
            let next = corners_o[(k + 1) % 4];
            // Sample each edge: distortion bends straight edges.
            for s in 0..8 {
                let t = s as f64 / 8.0;
                let p = pose
                    * nalgebra::Point3::new(
                        c[0] + t * (next[0] - c[0]),
                        c[1] + t * (next[1] - c[1]),
                        0.0,
                    );
                if p.z <= 1e-6 {
                    return None;
                }
                far = far.max(p.z);
                let uv = cam.pixel_from_normalised(&Vector2::new(p.x / p.z, p.y / p.z));
                if s == 0 {
                    corners[k] = uv;
                }
                lo = lo.inf(&uv.coords);
                hi = hi.sup(&uv.coords);
            }
        }
        let e1 = pose.rotation * Vector3::x();
        let e2 = pose.rotation * Vector3::y();
        let normal = pose.rotation * Vector3::z();
        let m = Matrix3::from_columns(&[e1, e2, pose.translation.vector]).try_inverse()?;
        // Plate units per pixel, at most: depth over focal length, stretched by the tilt.
        let tilt = normal.z.abs().max(0.2);
        let reach_px = 2.0 + 5.0 * self.edge_sigma().max(0.3);
        let band = reach_px * far / (cam.fx().min(cam.fy()) * tilt);
        self.plate_frame = Some((m, band));
        let clamp = |x: f64, max: usize| x.clamp(0.0, (max - 1) as f64) as usize;
        let (u_lo, u_hi) = (
            clamp((lo.x - reach_px).floor(), self.width),
            clamp((hi.x + reach_px).ceil(), self.width),
        );
        let (v_lo, v_hi) = (
            clamp((lo.y - reach_px).floor(), self.height),
            clamp((hi.y + reach_px).ceil(), self.height),
        );
        for v in v_lo..=v_hi {
            for u in u_lo..=u_hi {
                let p = v * self.width + u;
                let c = self.plate_coverage(&plate, &m, band, p);
                if c <= 0.0 {
                    continue;
                }
                let level = (self.background[p] as f64 * (1.0 + c * (plate.brightness - 1.0)))
                    .round() as i32;
                frame[v * stride + u] = to_grey(level + self.noise[offset + p] as i32);
            }
        }
        Some(corners)
    }

    /// Standard deviation of the edge response: blur and pixel integration combined (a unit
    /// box projects onto any direction with variance 1/12); 0 without blur.
    fn edge_sigma(&self) -> f64 {
        if self.config.blur_sigma_px > 0.0 {
            (self.config.blur_sigma_px.powi(2) + 1.0 / 12.0).sqrt()
        } else {
            0.0
        }
    }
}

/// 1/16 grey levels to a saturated, rounded 8-bit value.
#[inline]
fn to_grey(sublevels: i32) -> u8 {
    ((sublevels + 8) >> 4).clamp(0, 255) as u8
}

/// ρ (the plate distance from the hole's centre) at ideal normalised `(x, y)` through the
/// image-to-plate map `m`, and its gradient w.r.t. (x, y); none behind the plane.
#[inline]
fn ideal_gradient(m: &Matrix3<f64>, x: f64, y: f64) -> Option<(f64, Vector2<f64>)> {
    let q = m * Vector3::new(x, y, 1.0);
    if q.z <= 0.0 {
        return None;
    }
    let (a, b) = (q.x / q.z, q.y / q.z);
    let rho = (a * a + b * b).sqrt();
    // ∂(a, b)/∂(x, y) of the projective map, then ∂ρ.
    let iz2 = 1.0 / (q.z * q.z);
    let da_dx = (m[(0, 0)] * q.z - q.x * m[(2, 0)]) * iz2;
    let db_dx = (m[(1, 0)] * q.z - q.y * m[(2, 0)]) * iz2;
    let da_dy = (m[(0, 1)] * q.z - q.x * m[(2, 1)]) * iz2;
    let db_dy = (m[(1, 1)] * q.z - q.y * m[(2, 1)]) * iz2;
    let gradient = if rho > 0.0 {
        Vector2::new(a * da_dx + b * db_dx, a * da_dy + b * db_dy) / rho
    } else {
        Vector2::zeros()
    };
    Some((rho, gradient))
}

/// Coverage in [0, 1] of the pixel whose centre has ideal normalised coordinates `(x, y)` by
/// the hole of radius `r` whose plane coordinates are `m·(x, y, 1)`. Inside ρ² < `band[0]`
/// the pixel is covered, beyond ρ² > `band[1]` it is not (no division: compared as
/// q_x² + q_y² against band·q_z²). `to_pixels` turns the gradient of ρ w.r.t. (x, y) into
/// the gradient w.r.t. (u, v).
#[inline]
#[allow(clippy::too_many_arguments)]
fn hole_coverage(
    m: &Matrix3<f64>,
    r: f64,
    band: [f64; 2],
    x: f64,
    y: f64,
    edge_sigma: f64,
    curvature_shift: f64,
    to_pixels: &Matrix2<f64>,
) -> f64 {
    let q = m * Vector3::new(x, y, 1.0);
    if q.z <= 0.0 {
        return 0.0;
    }
    let (radial2, depth2) = (q.x * q.x + q.y * q.y, q.z * q.z);
    if radial2 < band[0] * depth2 {
        return 1.0;
    }
    if radial2 > band[1] * depth2 {
        return 0.0;
    }
    let Some((rho, gradient)) = ideal_gradient(m, x, y) else {
        return 0.0;
    };
    let g = to_pixels * gradient;
    let norm = g.norm();
    if norm <= 0.0 {
        return if rho < r { 1.0 } else { 0.0 };
    }
    // Signed distance to the edge in pixels, positive inside.
    let d = (r - rho) / norm;
    if edge_sigma > 0.0 {
        let z = (d - curvature_shift) / edge_sigma;
        // Beyond SATURATED_SIGMAS the response is 0 or 1 to within 3e-7: less than 1e-3 of a
        // sub-level, so no grey level changes.
        if z > SATURATED_SIGMAS {
            1.0
        } else if z < -SATURATED_SIGMAS {
            0.0
        } else {
            gaussian_cdf(z)
        }
    } else {
        box_coverage(d, g.x.abs() / norm, g.y.abs() / norm)
    }
}

/// Area of the unit pixel on the inner side of a straight edge at signed distance `d` from its
/// centre with unit normal `(nx, ny)` (absolute values): the CDF of the box projected on the
/// normal, a trapezoid.
fn box_coverage(d: f64, nx: f64, ny: f64) -> f64 {
    let (a, b) = if nx >= ny { (nx, ny) } else { (ny, nx) };
    let outer = 0.5 * (a + b);
    let inner = 0.5 * (a - b);
    let t = d.abs();
    let below = if t >= outer {
        0.0
    } else if t > inner {
        (outer - t).powi(2) / (2.0 * a * b)
    } else {
        0.5 - t / a
    };
    if d >= 0.0 { 1.0 - below } else { below }
}

/// Φ(x), |error| < 1.5e-7 (Abramowitz & Stegun 7.1.26 for erf).
fn gaussian_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector6};
    use vservo_math::camera::{Distortion, Intrinsics};
    use vservo_math::pose::isometry_from_pose_vector;

    /// The documented 640×480 test camera: 4 mm lens, 7.4 µm pixels (fx = fy ≈ 540.5 px).
    pub(crate) fn vga_camera(distortion: [f64; 4]) -> Camera {
        Camera::new(
            Intrinsics {
                focal_length: 0.4,
                pixel_pitch: [0.00074, 0.00074],
                resolution: [640, 480],
                principal_point: [319.5, 239.5],
            },
            Distortion::from_array(distortion),
        )
    }

    fn seed_holes() -> Vec<Circle> {
        [
            [5.0, 5.0, 0.0],
            [5.0, -5.0, 0.0],
            [-5.0, 5.0, 0.0],
            [-5.0, -5.0, 0.0],
            [0.0, 0.0, 3.0],
        ]
        .iter()
        .map(|p| Circle::facing_z(Point3::new(p[0], p[1], p[2]), 0.8))
        .collect()
    }

    #[test]
    fn box_coverage_is_a_cdf() {
        for (nx, ny) in [
            (1.0, 0.0),
            (0.8, 0.6),
            (
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ),
        ] {
            assert!((box_coverage(0.0, nx, ny) - 0.5).abs() < 1e-12);
            assert_eq!(box_coverage(2.0, nx, ny), 1.0);
            assert_eq!(box_coverage(-2.0, nx, ny), 0.0);
            let mut last = 0.0;
            for k in -100..=100 {
                let c = box_coverage(k as f64 * 0.01, nx, ny);
                assert!(c >= last - 1e-12);
                last = c;
            }
            assert!((box_coverage(0.3, nx, ny) + box_coverage(-0.3, nx, ny) - 1.0).abs() < 1e-12);
        }
        assert!((gaussian_cdf(1.0) - 0.841_344_746).abs() < 1e-6);
    }

    /// Noise-free, sharp: the drawn area is the ellipse's area and the drawn centroid its
    /// centre, to well under the 0.1 px the tracker is held to.
    #[test]
    fn holes_are_drawn_where_the_conic_says() {
        for blur in [0.0, 0.8] {
            let config = RenderConfig {
                noise_sigma: 0.0,
                blur_sigma_px: blur,
                illumination_gradient: [0.0, 0.0],
                ..RenderConfig::default()
            };
            let mut renderer = Renderer::new(vga_camera([0.0; 4]), &seed_holes(), config).unwrap();
            let mut frame = vec![0u8; 640 * 480];
            let pose = isometry_from_pose_vector(&Vector6::new(1.0, -0.5, 30.0, 0.2, 0.35, -0.3));
            let truth = renderer.render(&pose, &[], &mut frame, 640).unwrap();
            for hole in &truth.holes[..5] {
                assert!(hole.visible);
                let err = hole.rendered_centroid_px - hole.ellipse_centre_undistorted_px;
                assert!(err.norm() < 0.01, "blur {blur}: {err}");
            }
            // The drawn area matches the true one: a fronto-parallel circle of radius
            // f·r/Z = 540.5·0.8/30 px.
            let front = isometry_from_pose_vector(&Vector6::new(0.0, 0.0, 30.0, 0.0, 0.0, 0.0));
            let truth = renderer.render(&front, &[], &mut frame, 640).unwrap();
            let radius = vga_camera([0.0; 4]).fx() * 0.8 / 30.0;
            let area = std::f64::consts::PI * radius * radius;
            assert!(
                (truth.holes[0].area_px / area - 1.0).abs() < 1e-3,
                "{}",
                truth.holes[0].area_px
            );
            // The picture agrees: dark pixels at the hole, background elsewhere.
            let c = truth.holes[0].centre_px;
            let at = |u: f64, v: f64| frame[v.round() as usize * 640 + u.round() as usize];
            assert!(at(c.x, c.y) < 60);
            assert!(at(c.x + radius + 4.0, c.y) > 150);
        }
    }

    /// The optional plate: its corners are where the pose puts them, it is brighter than the
    /// background, and the holes on it keep their exact centroids.
    #[test]
    fn the_plate_shows_its_corners_and_carries_the_holes() {
        let config = RenderConfig {
            noise_sigma: 0.0,
            illumination_gradient: [0.0, 0.0],
            plate: Some(Plate {
                half_size: [8.0, 7.0],
                brightness: 1.2,
            }),
            ..RenderConfig::default()
        };
        let camera = vga_camera([-0.08, 0.01, 0.0, 0.0]);
        let mut renderer = Renderer::new(camera, &seed_holes(), config).unwrap();
        let mut frame = vec![0u8; 640 * 480];
        let pose = isometry_from_pose_vector(&Vector6::new(0.5, 0.3, 32.0, 0.1, 0.2, -0.15));
        let truth = renderer.render(&pose, &[], &mut frame, 640).unwrap();
        let corners = truth.corners_px.unwrap();
        let expected = camera
            .project(&(pose * Point3::new(8.0, 7.0, 0.0)))
            .unwrap();
        assert!((corners[0] - expected).norm() < 1e-9);
        let at = |p: Point2<f64>| frame[p.y.round() as usize * 640 + p.x.round() as usize];
        // Just inside and just outside a corner, along the diagonal to the plate's centre.
        let centre = camera.project(&(pose * Point3::origin())).unwrap();
        let inward = (centre - corners[2]).normalize();
        assert_eq!(at(corners[2] + 4.0 * inward), 228);
        assert_eq!(at(corners[2] - 4.0 * inward), 190);
        for hole in &truth.holes[..5] {
            assert!(hole.visible);
            // Distortion moves the centroid of the drawn ellipse a little from the distorted
            // ellipse centre (second order in the distortion): about 0.02 px here.
            let ideal = hole.ellipse_centre_undistorted_px;
            let x = Vector2::new(
                (ideal.x - 319.5) / camera.fx(),
                (ideal.y - 239.5) / camera.fy(),
            );
            let distorted_centre = camera.pixel_from_normalised(&x);
            let shift = (hole.rendered_centroid_px - distorted_centre).norm();
            println!("distortion shift of the centroid: {shift:.4} px");
            assert!(shift < 0.05, "{shift}");
        }
    }

    #[test]
    fn sensor_noise_has_the_configured_sigma_and_is_deterministic() {
        let config = RenderConfig {
            illumination_gradient: [0.0, 0.0],
            ..RenderConfig::default()
        };
        let pose = isometry_from_pose_vector(&Vector6::new(0.0, 0.0, 30.0, 0.0, 0.0, 0.0));
        let mut frames = Vec::new();
        for _ in 0..2 {
            let mut renderer = Renderer::new(vga_camera([0.0; 4]), &seed_holes(), config).unwrap();
            let mut a = vec![0u8; 640 * 480];
            let mut b = vec![0u8; 640 * 480];
            renderer.render(&pose, &[], &mut a, 640).unwrap();
            renderer.render(&pose, &[], &mut b, 640).unwrap();
            assert_ne!(a, b, "consecutive frames carry fresh noise");
            frames.push((a, b));
        }
        assert_eq!(frames[0], frames[1], "same seed, same frames");
        // The top rows are plain background at 190.
        let rows = &frames[0].0[..640 * 20];
        let mean = rows.iter().map(|&p| p as f64).sum::<f64>() / rows.len() as f64;
        let var = rows.iter().map(|&p| (p as f64 - mean).powi(2)).sum::<f64>() / rows.len() as f64;
        assert!((mean - 190.0).abs() < 0.1, "{mean}");
        assert!((var.sqrt() - 2.0).abs() < 0.05, "{}", var.sqrt());
    }

    #[test]
    fn occluded_and_clipped_holes_are_reported_invisible() {
        let mut renderer = Renderer::new(
            vga_camera([-0.2, 0.05, 0.0, 0.0]),
            &seed_holes(),
            RenderConfig::default(),
        )
        .unwrap();
        let mut frame = vec![0u8; 700 * 480];
        let pose = isometry_from_pose_vector(&Vector6::new(0.0, 0.0, 30.0, 0.0, 0.0, 0.0));
        let truth = renderer
            .render(&pose, &[false, true], &mut frame, 700)
            .unwrap();
        assert!(truth.holes[0].visible && !truth.holes[1].visible);
        let c = truth.holes[1].centre_px;
        assert!(frame[c.y.round() as usize * 700 + c.x.round() as usize] > 150);
        // Shifted so that hole 0 straddles the right border.
        let off = isometry_from_pose_vector(&Vector6::new(15.0, 0.0, 30.0, 0.0, 0.0, 0.0));
        let truth = renderer.render(&off, &[], &mut frame, 700).unwrap();
        assert!(!truth.holes[0].visible && truth.holes[2].visible);
    }

    #[test]
    fn bad_buffers_are_errors() {
        let mut renderer =
            Renderer::new(vga_camera([0.0; 4]), &seed_holes(), RenderConfig::default()).unwrap();
        let pose = Isometry3::translation(0.0, 0.0, 30.0);
        let mut small = vec![0u8; 640 * 479];
        assert!(matches!(
            renderer.render(&pose, &[], &mut small, 640),
            Err(RenderError::BufferTooSmall { .. })
        ));
        assert!(matches!(
            renderer.render(&pose, &[], &mut small, 600),
            Err(RenderError::StrideTooSmall { .. })
        ));
        let bad = RenderConfig {
            hole_albedo: 1.5,
            ..RenderConfig::default()
        };
        assert!(Renderer::new(vga_camera([0.0; 4]), &seed_holes(), bad).is_err());
    }
}

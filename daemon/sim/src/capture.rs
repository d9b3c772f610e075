//! Capturing a frame from a [`GeometryBuffer`] under a projector slide: the per-frame half of
//! the renderer (the geometry was traced once).
//!
//! Per camera pixel, irradiance (fraction of full scale) is
//! `E = ambient · ā + gain · Σ_s w_s · emit(slide at p_s)`, where `ā` is the mean albedo of
//! the pixel's subsamples, `w_s = albedo · cos θ · (600 mm / d)² / n²` for each lit subsample
//! `s` at projector pixel `p_s`, and `emit(v) = black + (1 − black) · v^γ_projector`, sampled
//! bilinearly from the slide (zero outside it). `E` is blurred with the Gaussian PSF, passed
//! through the camera response `E^(1/γ_camera)`, scaled to DN, given Gaussian noise (seeded,
//! deterministic, independent of thread count), rounded and clipped to the bit depth.

use crate::rig::{CameraSettings, ProjectorSettings};
use crate::trace::GeometryBuffer;
use crate::{GrayF32, SimError};
use image::{GrayImage, ImageBuffer, Luma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

/// A lit subsample: where it sits in the projector image and how much of the projector's
/// light it returns to its camera pixel (albedo · cos θ · falloff / subsamples per pixel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LitSample {
    pub projector_px: [f32; 2],
    pub weight: f32,
}

/// The light leaving each projector pixel under one slide (`black + (1 − black) · v^γ`):
/// computed once per slide and reused for every frame rendered under it (a slide is
/// projector-sized, so this costs as much as a camera frame's irradiance).
#[derive(Debug, Clone, PartialEq)]
pub struct EmittedLight {
    width: usize,
    height: usize,
    values: Vec<f32>,
}

impl EmittedLight {
    /// The light `projector` emits for `slide`.
    pub fn new(slide: &GrayF32, projector: &ProjectorSettings) -> Self {
        Self {
            width: slide.width() as usize,
            height: slide.height() as usize,
            values: emitted_light(slide, projector),
        }
    }
}

/// The noise-free camera signal under one slide's light (irradiance, PSF and response, as a
/// fraction of full scale, not yet clipped): computed once per slide and quantised with fresh
/// noise for every frame grabbed under it ([`GeometryBuffer::capture_raw_signal`]). A frame made
/// this way is the same, pixel for pixel, as [`GeometryBuffer::capture_raw_lit`]'s.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSignal {
    width: u32,
    height: u32,
    values: Vec<f32>,
}

/// Output bit depth of the simulated camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BitDepth {
    /// 0..=255.
    #[default]
    Eight,
    /// 0..=65535.
    Sixteen,
}

impl BitDepth {
    /// The largest digital number.
    pub fn full_scale(self) -> f64 {
        match self {
            BitDepth::Eight => 255.0,
            BitDepth::Sixteen => 65535.0,
        }
    }
}

/// The quantised frame as the camera delivers it.
#[derive(Debug, Clone, PartialEq)]
pub enum RawFrame {
    /// 8-bit grey.
    Gray8(GrayImage),
    /// 16-bit grey.
    Gray16(ImageBuffer<Luma<u16>, Vec<u16>>),
}

/// One simulated camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SimFrame {
    /// The integer frame.
    pub raw: RawFrame,
    /// The integer frame divided by full scale (`[0, 1]`), as decoders take it.
    pub normalized: GrayF32,
    /// The same frame without noise and quantisation (after PSF and response, clipped to
    /// `[0, 1]`): the ideal signal, for diagnostics and noise measurements.
    pub clean: GrayF32,
}

impl GeometryBuffer {
    /// Captures a frame under `slide` with the rig's settings. The slide is shown with its
    /// top-left pixel at projector pixel (0, 0); projector pixels it does not cover are dark.
    /// Values are clamped to `[0, 1]`. The same `noise_seed` gives the same frame.
    pub fn capture(&self, slide: &GrayF32, noise_seed: u64) -> SimFrame {
        render(self, slide, noise_seed, &self.camera, &self.projector)
    }

    /// [`capture`](Self::capture)'s integer frame only (the same pixels, without the
    /// normalised and clean copies): what a simulated camera delivers, at less cost.
    pub fn capture_raw(&self, slide: &GrayF32, noise_seed: u64) -> RawFrame {
        self.capture_raw_lit(&EmittedLight::new(slide, &self.projector), noise_seed)
    }

    /// [`capture_raw`](Self::capture_raw) under light already computed for a slide with
    /// this buffer's projector settings ([`EmittedLight::new`]): the same pixels.
    pub fn capture_raw_lit(&self, light: &EmittedLight, noise_seed: u64) -> RawFrame {
        let signal = camera_signal(self, light, &self.camera, self.projector.gain);
        quantise(self, &signal, noise_seed, &self.camera, None)
    }

    /// The noise-free signal under `light` with this buffer's settings: the costly,
    /// slide-dependent half of a frame (lit subsamples, PSF, response).
    pub fn signal_lit(&self, light: &EmittedLight) -> CameraSignal {
        CameraSignal {
            width: self.width,
            height: self.height,
            values: camera_signal(self, light, &self.camera, self.projector.gain),
        }
    }

    /// A frame from a signal made by a buffer of this size ([`signal_lit`](Self::signal_lit)):
    /// noise seeded by `noise_seed`, rounding and clipping only. A signal of another size is
    /// refused.
    pub fn capture_raw_signal(
        &self,
        signal: &CameraSignal,
        noise_seed: u64,
    ) -> Result<RawFrame, SimError> {
        if (signal.width, signal.height) != (self.width, self.height) {
            return Err(SimError::Invalid {
                field: "signal",
                reason: format!(
                    "{}×{} signal for a {}×{} camera",
                    signal.width, signal.height, self.width, self.height
                ),
            });
        }
        Ok(quantise(
            self,
            &signal.values,
            noise_seed,
            &self.camera,
            None,
        ))
    }

    /// Captures with other camera or projector settings over the same geometry (the
    /// `supersampling` of `camera` is ignored: it was fixed at trace time).
    pub fn capture_with(
        &self,
        slide: &GrayF32,
        noise_seed: u64,
        camera: &CameraSettings,
        projector: &ProjectorSettings,
    ) -> Result<SimFrame, SimError> {
        camera.validate()?;
        projector.validate()?;
        Ok(render(self, slide, noise_seed, camera, projector))
    }

    /// Irradiance (fraction of full scale, before PSF and response) under `slide`.
    pub fn irradiance(
        &self,
        slide: &GrayF32,
        camera: &CameraSettings,
        projector: &ProjectorSettings,
    ) -> Vec<f32> {
        self.irradiance_lit(&EmittedLight::new(slide, projector), camera, projector.gain)
    }

    fn irradiance_lit(&self, light: &EmittedLight, camera: &CameraSettings, gain: f64) -> Vec<f32> {
        let (emitted, sw, sh) = (&light.values, light.width, light.height);
        let gain = gain as f32;
        let ambient = camera.ambient as f32;
        let w = self.width as usize;
        let mut out = vec![0.0f32; self.ambient_albedo.len()];
        out.par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(y, row)| {
                for (x, e) in row.iter_mut().enumerate() {
                    let i = y * w + x;
                    let (a, b) = (
                        self.lit_offsets[i] as usize,
                        self.lit_offsets[i + 1] as usize,
                    );
                    let mut sum = 0.0f32;
                    for s in &self.lit[a..b] {
                        sum += s.weight * bilinear(emitted, sw, sh, s.projector_px);
                    }
                    *e = ambient * self.ambient_albedo[i] + gain * sum;
                }
            });
        out
    }
}

fn render(
    buffer: &GeometryBuffer,
    slide: &GrayF32,
    noise_seed: u64,
    camera: &CameraSettings,
    projector: &ProjectorSettings,
) -> SimFrame {
    let (w, h) = (buffer.width, buffer.height);
    let light = EmittedLight::new(slide, projector);
    let signal = camera_signal(buffer, &light, camera, projector.gain);
    let pixels = signal.len();
    let mut normalized = vec![0.0f32; pixels];
    let mut clean = vec![0.0f32; pixels];
    let raw = quantise(
        buffer,
        &signal,
        noise_seed,
        camera,
        Some((&mut normalized, &mut clean)),
    );
    let normalized = GrayF32::from_vec(w, h, normalized);
    let clean = GrayF32::from_vec(w, h, clean);
    // The buffers are built with exactly w·h samples, so `from_vec` cannot fail.
    let (Some(normalized), Some(clean)) = (normalized, clean) else {
        unreachable!("buffers have w·h samples")
    };
    SimFrame {
        raw,
        normalized,
        clean,
    }
}

/// The camera signal (fraction of full scale) under `light` with projector gain `gain`:
/// irradiance, PSF, response.
fn camera_signal(
    buffer: &GeometryBuffer,
    light: &EmittedLight,
    camera: &CameraSettings,
    gain: f64,
) -> Vec<f32> {
    let mut signal = buffer.irradiance_lit(light, camera, gain);
    gaussian_blur(&mut signal, buffer.width as usize, camera.psf_sigma_px);
    let inv_gamma = (1.0 / camera.response_gamma) as f32;
    let linear = camera.response_gamma == 1.0;
    signal.par_iter_mut().for_each(|v| {
        let e = v.max(0.0);
        *v = if linear { e } else { e.powf(inv_gamma) };
    });
    signal
}

/// Noise, rounding and clipping of `signal` into the camera's integer frame; with `copies`,
/// also the normalised frame and the clean signal clipped to `[0, 1]`.
fn quantise(
    buffer: &GeometryBuffer,
    signal: &[f32],
    noise_seed: u64,
    camera: &CameraSettings,
    copies: Option<(&mut [f32], &mut [f32])>,
) -> RawFrame {
    let (w, h) = (buffer.width, buffer.height);
    let full = camera.bit_depth.full_scale();
    let sigma = camera.noise_dn;
    let wu = (w as usize).max(1);
    let inv_full = (1.0 / full) as f32;
    let mut dn = vec![0u16; signal.len()];
    let quantise_row = |y: usize, dn_row: &mut [u16], signal_row: &[f32]| {
        let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
        // One independent stream per row: the result does not depend on scheduling.
        rng.set_stream(y as u64);
        for (d, &v) in dn_row.iter_mut().zip(signal_row) {
            let noise: f64 = if sigma > 0.0 {
                StandardNormal.sample(&mut rng)
            } else {
                0.0
            };
            let value = (f64::from(v) * full + sigma * noise)
                .round()
                .clamp(0.0, full);
            // Rounded and clamped to 0..=full ≤ 65535: the cast is exact.
            *d = value as u16;
        }
    };
    match copies {
        None => dn
            .par_chunks_mut(wu)
            .zip(signal.par_chunks(wu))
            .enumerate()
            .for_each(|(y, (dn_row, signal_row))| quantise_row(y, dn_row, signal_row)),
        Some((normalized, clean)) => dn
            .par_chunks_mut(wu)
            .zip(normalized.par_chunks_mut(wu))
            .zip(clean.par_chunks_mut(wu))
            .zip(signal.par_chunks(wu))
            .enumerate()
            .for_each(|(y, (((dn_row, norm_row), clean_row), signal_row))| {
                quantise_row(y, dn_row, signal_row);
                for (((n, c), &d), &v) in norm_row
                    .iter_mut()
                    .zip(clean_row.iter_mut())
                    .zip(dn_row.iter())
                    .zip(signal_row)
                {
                    *n = f32::from(d) * inv_full;
                    *c = v.clamp(0.0, 1.0);
                }
            }),
    }
    let raw = match camera.bit_depth {
        // 8-bit values are at most 255: the cast is exact.
        BitDepth::Eight => {
            GrayImage::from_vec(w, h, dn.iter().map(|&d| d as u8).collect()).map(RawFrame::Gray8)
        }
        BitDepth::Sixteen => ImageBuffer::from_vec(w, h, dn).map(RawFrame::Gray16),
    };
    // `dn` has exactly w·h samples, so `from_vec` cannot fail.
    let Some(raw) = raw else {
        unreachable!("buffers have w·h samples")
    };
    raw
}

/// Light leaving each projector pixel for slide value v: `black + (1 − black) · v^γ`.
fn emitted_light(slide: &GrayF32, projector: &ProjectorSettings) -> Vec<f32> {
    let black = projector.black_level as f32;
    let gamma = projector.gamma as f32;
    let linear = projector.gamma == 1.0;
    slide
        .as_raw()
        .par_iter()
        .map(|&v| {
            let v = v.clamp(0.0, 1.0);
            black + (1.0 - black) * if linear { v } else { v.powf(gamma) }
        })
        .collect()
}

/// Bilinear sample of a `w × h` image at pixel coordinates `p` (pixel centres at integers).
/// Zero outside `[-0.5, w - 0.5) × [-0.5, h - 0.5)`; edge pixels extend to the border.
#[inline]
fn bilinear(image: &[f32], w: usize, h: usize, p: [f32; 2]) -> f32 {
    let (x, y) = (p[0], p[1]);
    if !(x >= -0.5 && y >= -0.5 && x < w as f32 - 0.5 && y < h as f32 - 0.5) {
        return 0.0;
    }
    let xc = x.clamp(0.0, (w - 1) as f32);
    let yc = y.clamp(0.0, (h - 1) as f32);
    // Non-negative after the clamp, so truncation is the floor (and no libm call).
    let (x0, y0) = (xc as usize, yc as usize);
    let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let top = image[y0 * w + x0] * (1.0 - fx) + image[y0 * w + x1] * fx;
    let bottom = image[y1 * w + x0] * (1.0 - fx) + image[y1 * w + x1] * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Separable Gaussian blur of a row-major image in place, radius ⌈3σ⌉, edges replicated.
fn gaussian_blur(image: &mut [f32], width: usize, sigma: f64) {
    if sigma <= 0.0 || width == 0 || image.is_empty() {
        return;
    }
    let height = image.len() / width;
    let radius = (3.0 * sigma).ceil() as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0.0f32; image.len()];
    tmp.par_chunks_mut(width)
        .zip(image.par_chunks(width))
        .for_each(|(out, row)| {
            for (x, o) in out.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (k, &kv) in kernel.iter().enumerate() {
                    acc += kv * row[clamp(x as isize + k as isize - radius, width)];
                }
                *o = acc;
            }
        });
    image
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(y, out)| {
            out.iter_mut().for_each(|o| *o = 0.0);
            for (k, &kv) in kernel.iter().enumerate() {
                let src = clamp(y as isize + k as isize - radius, height);
                let row = &tmp[src * width..(src + 1) * width];
                for (o, &v) in out.iter_mut().zip(row) {
                    *o += kv * v;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_is_exact_on_a_linear_ramp_and_zero_outside() {
        let (w, h) = (8usize, 4usize);
        let img: Vec<f32> = (0..w * h)
            .map(|i| (i % w) as f32 * 0.1 + (i / w) as f32 * 0.01)
            .collect();
        let v = bilinear(&img, w, h, [2.25, 1.5]);
        assert!((v - (0.225 + 0.015)).abs() < 1e-6, "{v}");
        assert_eq!(bilinear(&img, w, h, [-0.6, 1.0]), 0.0);
        assert_eq!(bilinear(&img, w, h, [7.5, 1.0]), 0.0);
        // Inside the half-pixel border the edge pixel extends.
        assert!((bilinear(&img, w, h, [-0.4, 0.0]) - 0.0).abs() < 1e-7);
    }

    #[test]
    fn a_frame_from_a_kept_signal_equals_a_frame_rendered_whole() {
        let mut rig = crate::SimRig::default_booth();
        rig.camera.supersampling = 1;
        let geometry = rig.trace(&crate::Scene::default_plane()).unwrap();
        let slide = GrayF32::from_fn(1280, 1024, |x, _| {
            image::Luma([0.5 + 0.5 * (x as f32 * 0.3).sin()])
        });
        let light = EmittedLight::new(&slide, &rig.projector);
        let signal = geometry.signal_lit(&light);
        for seed in [1, 2] {
            assert_eq!(
                geometry.capture_raw_signal(&signal, seed).unwrap(),
                geometry.capture_raw_lit(&light, seed)
            );
        }
        assert_ne!(
            geometry.capture_raw_signal(&signal, 1).unwrap(),
            geometry.capture_raw_signal(&signal, 2).unwrap(),
            "noise differs between frames"
        );
        rig.calibration.camera.width = 640;
        rig.calibration.camera.height = 512;
        let other = rig.trace(&crate::Scene::default_plane()).unwrap();
        assert!(matches!(
            other.capture_raw_signal(&signal, 1),
            Err(SimError::Invalid {
                field: "signal",
                ..
            })
        ));
    }

    #[test]
    fn blur_preserves_a_constant_and_the_mean() {
        let w = 16;
        let mut img = vec![0.5f32; w * 12];
        gaussian_blur(&mut img, w, 1.3);
        assert!(img.iter().all(|v| (v - 0.5).abs() < 1e-6));
        let mut spike = vec![0.0f32; w * 12];
        spike[6 * w + 8] = 1.0;
        gaussian_blur(&mut spike, w, 0.7);
        let sum: f32 = spike.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "{sum}");
        assert!(spike[6 * w + 8] > spike[6 * w + 9] && spike[6 * w + 9] > spike[6 * w + 10]);
    }
}

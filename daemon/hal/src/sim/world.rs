//! The simulated world: the rig, the object (face, sphere, plane) and an optional backdrop
//! behind it, traced once, then rendered under any slide.
//!
//! `rig-sim` scenes hold one object, so the backdrop is composed here from two traces through
//! `rig-sim`'s public API: per camera pixel the object's rendering where the object's
//! pixel-centre ray hits it, the backdrop's elsewhere. The backdrop can be limited to a strip
//! (a white card on the wall above the subject's head, which carries the frame code), so that
//! the rest of the background stays dark as in a booth. Known simplification: the object casts
//! no shadow on the backdrop.

use crate::frame::{PixelFormat, Pixels};
use rig_fringe::GrayF32;
use rig_sim::capture::RawFrame;
use rig_sim::{
    BitDepth, CameraSignal, EmittedLight, GeometryBuffer, GroundTruth, Scene, SimError, SimRig,
};

/// A backdrop behind the object.
#[derive(Debug, Clone, PartialEq)]
pub struct Backdrop {
    /// Its surface (typically a plane behind the head).
    pub scene: Scene,
    /// Limit it to the camera pixels that see these projector rows `[first, last]` on it (a
    /// strip); `None`: the whole surface.
    pub projector_rows: Option<(f64, f64)>,
}

/// A traced scene ready to render.
#[derive(Debug)]
pub struct SimWorld {
    rig: SimRig,
    object: GeometryBuffer,
    backdrop: Option<GeometryBuffer>,
    /// Per camera pixel: shows the backdrop (the object misses it and the strip covers it).
    shows_backdrop: Vec<bool>,
}

impl SimWorld {
    /// Traces `object` (and `backdrop`, with one ray per pixel: it only carries the frame code)
    /// with `rig`. Slow (a second or so at 1280 × 1024): do it once at startup.
    pub fn trace(
        rig: SimRig,
        object: &Scene,
        backdrop: Option<&Backdrop>,
    ) -> Result<Self, SimError> {
        let traced = rig.trace(object)?;
        let (backdrop_buffer, shows_backdrop) = match backdrop {
            Some(b) => {
                let mut cheap = rig.clone();
                cheap.camera.supersampling = 1;
                let buffer = cheap.trace(&b.scene)?;
                let truth = buffer.ground_truth();
                let object_seen = &traced.ground_truth().camera_sees_surface;
                let shows: Vec<bool> = (0..object_seen.len())
                    .map(|i| {
                        let in_strip = match b.projector_rows {
                            Some((first, last)) => {
                                truth.both_see[i] && (first..=last).contains(&truth.projector_y[i])
                            }
                            None => truth.camera_sees_surface[i],
                        };
                        !object_seen[i] && in_strip
                    })
                    .collect();
                (Some(buffer), shows)
            }
            None => (None, Vec::new()),
        };
        Ok(Self {
            rig,
            object: traced,
            backdrop: backdrop_buffer,
            shows_backdrop,
        })
    }

    /// The rig (its calibration is exact).
    pub fn rig(&self) -> &SimRig {
        &self.rig
    }

    /// Ground truth of the object (not the backdrop).
    pub fn object_truth(&self) -> &GroundTruth {
        self.object.ground_truth()
    }

    /// Camera size `(width, height)`.
    pub fn camera_size(&self) -> (u32, u32) {
        (self.object.width(), self.object.height())
    }

    /// Pixel format of the rendered frames.
    pub fn pixel_format(&self) -> PixelFormat {
        match self.rig.camera.bit_depth {
            BitDepth::Eight => PixelFormat::Gray8,
            BitDepth::Sixteen => PixelFormat::Gray16,
        }
    }

    /// Per camera pixel, the projector pixel `(x, y)` its centre ray sees (object first, then
    /// backdrop), NaN where neither is lit by the projector. What a real rig measures once, by
    /// decoding a phase-shift capture of the empty booth.
    pub fn projector_map(&self) -> (Vec<f64>, Vec<f64>) {
        let o = self.object.ground_truth();
        let mut xs = Vec::with_capacity(o.projector_x.len());
        let mut ys = Vec::with_capacity(o.projector_x.len());
        for i in 0..o.projector_x.len() {
            let from = if o.camera_sees_surface[i] {
                Some(o)
            } else if self.shows_backdrop.get(i).copied().unwrap_or(false) {
                self.backdrop.as_ref().map(GeometryBuffer::ground_truth)
            } else {
                None
            };
            match from {
                Some(t) if t.both_see[i] => {
                    xs.push(t.projector_x[i]);
                    ys.push(t.projector_y[i]);
                }
                _ => {
                    xs.push(f64::NAN);
                    ys.push(f64::NAN);
                }
            }
        }
        (xs, ys)
    }

    /// The light the projector emits for `slide` (the object and the backdrop share it).
    pub fn light(&self, slide: &GrayF32) -> EmittedLight {
        EmittedLight::new(slide, &self.rig.projector)
    }

    /// Renders one frame under `slide` with noise seed `seed`.
    pub fn render(&self, slide: &GrayF32, seed: u64) -> Pixels {
        self.render_lit(&self.light(slide), seed)
    }

    /// [`render`](Self::render) under a slide's light computed once ([`SimWorld::light`]),
    /// for the many frames grabbed under one slide.
    pub fn render_lit(&self, light: &EmittedLight, seed: u64) -> Pixels {
        match self.render_signal(&self.signal(light), seed) {
            Ok(pixels) => pixels,
            // The signal was made by this world: its sizes and backdrop are this world's.
            Err(e) => unreachable!("a world's own signal: {e}"),
        }
    }

    /// The noise-free signal of the object (and backdrop) under `light`: the costly half of a
    /// frame, the same for every frame grabbed under one slide.
    pub fn signal(&self, light: &EmittedLight) -> WorldSignal {
        WorldSignal {
            object: self.object.signal_lit(light),
            backdrop: self.backdrop.as_ref().map(|b| b.signal_lit(light)),
        }
    }

    /// One frame from a signal of this world ([`SimWorld::signal`]) with noise seed `seed`:
    /// the same pixels as [`render_lit`](Self::render_lit) under the signal's light. A signal
    /// of another world (another size, or without this world's backdrop) is refused.
    pub fn render_signal(&self, signal: &WorldSignal, seed: u64) -> Result<Pixels, SimError> {
        let object = self.object.capture_raw_signal(&signal.object, seed)?;
        let (Some(backdrop), Some(back_signal)) = (&self.backdrop, &signal.backdrop) else {
            if self.backdrop.is_some() != signal.backdrop.is_some() {
                return Err(SimError::Invalid {
                    field: "signal",
                    reason: "the signal's backdrop does not match the world's".into(),
                });
            }
            return Ok(raw_pixels(object));
        };
        let back = backdrop.capture_raw_signal(back_signal, seed ^ 0x9e37_79b9_7f4a_7c15)?;
        let shows = &self.shows_backdrop;
        Ok(match (raw_pixels(object), raw_pixels(back)) {
            (Pixels::Gray8(mut o), Pixels::Gray8(b)) => {
                compose(&mut o, &b, shows);
                Pixels::Gray8(o)
            }
            (Pixels::Gray16(mut o), Pixels::Gray16(b)) => {
                compose(&mut o, &b, shows);
                Pixels::Gray16(o)
            }
            // Both traces share the rig's bit depth, so the formats always agree.
            (o, _) => o,
        })
    }
}

/// The noise-free signal of a [`SimWorld`] under one slide (object and backdrop).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldSignal {
    object: CameraSignal,
    backdrop: Option<CameraSignal>,
}

fn compose<T: Copy>(object: &mut [T], backdrop: &[T], shows_backdrop: &[bool]) {
    for ((o, &b), &shows) in object.iter_mut().zip(backdrop).zip(shows_backdrop) {
        if shows {
            *o = b;
        }
    }
}

fn raw_pixels(raw: RawFrame) -> Pixels {
    match raw {
        RawFrame::Gray8(img) => Pixels::Gray8(img.into_raw()),
        RawFrame::Gray16(img) => Pixels::Gray16(img.into_raw()),
    }
}

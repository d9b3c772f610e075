//! Capture format negotiation on plain data: what was asked for ([`CaptureRequest`]), what the
//! driver set ([`CaptureMode`]), and every difference between them ([`Adjustment`]).
//!
//! V4L2 drivers never refuse `VIDIOC_S_FMT`; they silently adjust size, pixel format and
//! frame interval to something they support. [`Negotiation::between`] makes each adjustment
//! explicit so the caller can decide whether to accept it.

use std::fmt;

/// A V4L2 pixel format code (four ASCII bytes, e.g. `GREY`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FourCc(pub [u8; 4]);

impl FourCc {
    /// The format code as V4L2's little-endian `u32`.
    pub fn to_u32(self) -> u32 {
        u32::from_le_bytes(self.0)
    }

    /// The format code from V4L2's little-endian `u32`.
    pub fn from_u32(code: u32) -> Self {
        Self(code.to_le_bytes())
    }
}

impl fmt::Display for FourCc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for &b in &self.0 {
            if b.is_ascii_graphic() || b == b' ' {
                write!(f, "{}", char::from(b))?;
            } else {
                write!(f, "\\x{b:02x}")?;
            }
        }
        Ok(())
    }
}

/// The camera pixel formats this backend can turn into grey frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SourceFormat {
    /// `GREY`: 8-bit luma.
    Grey,
    /// `Y16 `: 16-bit little-endian luma.
    Y16,
    /// `YUYV`: packed 4:2:2; the luma bytes are kept.
    Yuyv,
    /// `MJPG`: motion JPEG, decoded to 8-bit luma.
    Mjpeg,
}

impl SourceFormat {
    /// Every supported format, in the order a caller without a preference would try them
    /// (the deepest and cheapest to convert first).
    pub const ALL: [SourceFormat; 4] = [
        SourceFormat::Y16,
        SourceFormat::Grey,
        SourceFormat::Yuyv,
        SourceFormat::Mjpeg,
    ];

    /// The V4L2 format code.
    pub fn fourcc(self) -> FourCc {
        FourCc(match self {
            SourceFormat::Grey => *b"GREY",
            SourceFormat::Y16 => *b"Y16 ",
            SourceFormat::Yuyv => *b"YUYV",
            SourceFormat::Mjpeg => *b"MJPG",
        })
    }

    /// The supported format with this code, if any.
    pub fn from_fourcc(code: FourCc) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.fourcc() == code)
    }

    /// Whether frames in this format become 16-bit grey (otherwise 8-bit).
    pub fn is_16_bit(self) -> bool {
        self == SourceFormat::Y16
    }

    /// Bytes per pixel of the packed (uncompressed) layout; `None` for MJPEG.
    pub fn bytes_per_pixel(self) -> Option<u32> {
        match self {
            SourceFormat::Grey => Some(1),
            SourceFormat::Y16 | SourceFormat::Yuyv => Some(2),
            SourceFormat::Mjpeg => None,
        }
    }
}

/// A frame interval (seconds per frame) as V4L2 expresses it: `numerator / denominator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameInterval {
    /// Numerator (seconds).
    pub numerator: u32,
    /// Denominator.
    pub denominator: u32,
}

impl FrameInterval {
    /// `1 / fps` seconds.
    pub fn from_fps(fps: u32) -> Self {
        Self {
            numerator: 1,
            denominator: fps,
        }
    }

    /// Frames per second (`None` for a zero numerator, which drivers use for "unknown").
    pub fn fps(self) -> Option<f64> {
        (self.numerator != 0).then(|| f64::from(self.denominator) / f64::from(self.numerator))
    }

    /// Whether two intervals are the same rate (`1/30` equals `2/60`).
    pub fn same_rate(self, other: FrameInterval) -> bool {
        u64::from(self.numerator) * u64::from(other.denominator)
            == u64::from(other.numerator) * u64::from(self.denominator)
    }
}

impl fmt::Display for FrameInterval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.fps() {
            Some(fps) => write!(
                f,
                "{}/{} s ({fps:.3} fps)",
                self.numerator, self.denominator
            ),
            None => write!(f, "{}/{} s", self.numerator, self.denominator),
        }
    }
}

/// What the caller asks the camera for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CaptureRequest {
    /// Pixel format.
    pub format: SourceFormat,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Frame interval; `None` leaves the driver's current rate.
    pub interval: Option<FrameInterval>,
}

/// What the driver set (`VIDIOC_S_FMT` / `VIDIOC_S_PARM` results).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CaptureMode {
    /// Pixel format code.
    pub fourcc: FourCc,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes per row (for packed formats; 0 for compressed ones).
    pub bytes_per_line: u32,
    /// Maximum bytes in one buffer.
    pub size_image: u32,
    /// Frame interval, when the driver reports one.
    pub interval: Option<FrameInterval>,
}

/// One way in which the driver's mode differs from the request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Adjustment {
    /// A different pixel format.
    PixelFormat {
        /// Asked for.
        requested: FourCc,
        /// Set.
        got: FourCc,
    },
    /// A different size.
    Size {
        /// Asked for `(width, height)`.
        requested: (u32, u32),
        /// Set.
        got: (u32, u32),
    },
    /// A different frame rate (or none reported).
    Interval {
        /// Asked for.
        requested: FrameInterval,
        /// Set (`None`: the driver cannot set or report the rate).
        got: Option<FrameInterval>,
    },
}

impl fmt::Display for Adjustment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Adjustment::PixelFormat { requested, got } => {
                write!(f, "pixel format {requested} -> {got}")
            }
            Adjustment::Size { requested, got } => write!(
                f,
                "size {}x{} -> {}x{}",
                requested.0, requested.1, got.0, got.1
            ),
            Adjustment::Interval {
                requested,
                got: Some(got),
            } => write!(f, "frame interval {requested} -> {got}"),
            Adjustment::Interval {
                requested,
                got: None,
            } => write!(f, "frame interval {requested} -> not settable"),
        }
    }
}

/// The result of configuring a camera: request, driver mode, and their differences.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Negotiation {
    /// What was asked for.
    pub requested: CaptureRequest,
    /// What the driver set.
    pub got: CaptureMode,
    /// Every difference, in the order pixel format, size, interval.
    pub adjustments: Vec<Adjustment>,
}

impl Negotiation {
    /// Compares a request with the driver's mode.
    pub fn between(requested: CaptureRequest, got: CaptureMode) -> Self {
        let mut adjustments = Vec::new();
        let want = requested.format.fourcc();
        if got.fourcc != want {
            adjustments.push(Adjustment::PixelFormat {
                requested: want,
                got: got.fourcc,
            });
        }
        if (got.width, got.height) != (requested.width, requested.height) {
            adjustments.push(Adjustment::Size {
                requested: (requested.width, requested.height),
                got: (got.width, got.height),
            });
        }
        if let Some(want) = requested.interval {
            let same = got.interval.is_some_and(|g| g.same_rate(want));
            if !same {
                adjustments.push(Adjustment::Interval {
                    requested: want,
                    got: got.interval,
                });
            }
        }
        Self {
            requested,
            got,
            adjustments,
        }
    }

    /// Whether the driver set exactly what was asked for.
    pub fn is_exact(&self) -> bool {
        self.adjustments.is_empty()
    }

    /// The supported format the driver actually set (`None` when it switched to one this
    /// backend cannot convert).
    pub fn source_format(&self) -> Option<SourceFormat> {
        SourceFormat::from_fourcc(self.got.fourcc)
    }
}

impl fmt::Display for Negotiation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {}x{}",
            self.got.fourcc, self.got.width, self.got.height
        )?;
        if let Some(i) = self.got.interval {
            write!(f, " at {i}")?;
        }
        if self.is_exact() {
            f.write_str(" (as requested)")
        } else {
            f.write_str(" (driver adjusted: ")?;
            for (k, a) in self.adjustments.iter().enumerate() {
                if k > 0 {
                    f.write_str(", ")?;
                }
                write!(f, "{a}")?;
            }
            f.write_str(")")
        }
    }
}

/// Why a driver's mode cannot be used even though `VIDIOC_S_FMT` succeeded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModeError {
    /// Rows shorter than the pixels they must hold.
    #[error("{fourcc} {width}x{height}: bytes per line {bytes_per_line} < {needed}")]
    StrideTooSmall {
        /// Format.
        fourcc: FourCc,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Driver's stride.
        bytes_per_line: u32,
        /// Minimum stride for the width.
        needed: u64,
    },
    /// Buffers smaller than one frame.
    #[error("{fourcc} {width}x{height}: image size {size_image} < {needed}")]
    ImageTooSmall {
        /// Format.
        fourcc: FourCc,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Driver's buffer size.
        size_image: u32,
        /// Minimum for the stride and height.
        needed: u64,
    },
    /// Zero width or height.
    #[error("{fourcc}: empty frame size {width}x{height}")]
    Empty {
        /// Format.
        fourcc: FourCc,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
}

impl CaptureMode {
    /// Checks that buffers in this mode can hold a `format` frame (stride and size large
    /// enough, non-empty). MJPEG is only checked for a non-empty size.
    pub fn check_layout(&self, format: SourceFormat) -> Result<(), ModeError> {
        if self.width == 0 || self.height == 0 {
            return Err(ModeError::Empty {
                fourcc: self.fourcc,
                width: self.width,
                height: self.height,
            });
        }
        let Some(bpp) = format.bytes_per_pixel() else {
            return Ok(());
        };
        let needed = u64::from(self.width) * u64::from(bpp);
        if u64::from(self.bytes_per_line) < needed {
            return Err(ModeError::StrideTooSmall {
                fourcc: self.fourcc,
                width: self.width,
                height: self.height,
                bytes_per_line: self.bytes_per_line,
                needed,
            });
        }
        let needed_size = u64::from(self.bytes_per_line) * u64::from(self.height);
        if u64::from(self.size_image) < needed_size {
            return Err(ModeError::ImageTooSmall {
                fourcc: self.fourcc,
                width: self.width,
                height: self.height,
                size_image: self.size_image,
                needed: needed_size,
            });
        }
        Ok(())
    }
}

/// Whether `format` is among the driver's offered codes (`VIDIOC_ENUM_FMT`).
pub fn is_offered(format: SourceFormat, offered: &[FourCc]) -> bool {
    offered.contains(&format.fourcc())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(format: SourceFormat, w: u32, h: u32, fps: Option<u32>) -> CaptureRequest {
        CaptureRequest {
            format,
            width: w,
            height: h,
            interval: fps.map(FrameInterval::from_fps),
        }
    }

    fn mode(
        fourcc: &[u8; 4],
        w: u32,
        h: u32,
        bpl: u32,
        interval: Option<FrameInterval>,
    ) -> CaptureMode {
        CaptureMode {
            fourcc: FourCc(*fourcc),
            width: w,
            height: h,
            bytes_per_line: bpl,
            size_image: bpl * h,
            interval,
        }
    }

    #[test]
    fn exact_mode_has_no_adjustments() {
        let n = Negotiation::between(
            request(SourceFormat::Grey, 1280, 1024, Some(60)),
            mode(
                b"GREY",
                1280,
                1024,
                1280,
                Some(FrameInterval {
                    numerator: 2,
                    denominator: 120,
                }),
            ),
        );
        assert!(n.is_exact(), "{n}");
        assert_eq!(n.source_format(), Some(SourceFormat::Grey));
        assert!(n.to_string().contains("as requested"));
    }

    #[test]
    fn driver_adjustments_are_all_reported() {
        let n = Negotiation::between(
            request(SourceFormat::Y16, 1300, 1000, Some(60)),
            mode(b"YUYV", 1280, 960, 2560, Some(FrameInterval::from_fps(30))),
        );
        assert_eq!(
            n.adjustments,
            vec![
                Adjustment::PixelFormat {
                    requested: FourCc(*b"Y16 "),
                    got: FourCc(*b"YUYV")
                },
                Adjustment::Size {
                    requested: (1300, 1000),
                    got: (1280, 960)
                },
                Adjustment::Interval {
                    requested: FrameInterval::from_fps(60),
                    got: Some(FrameInterval::from_fps(30))
                },
            ]
        );
        assert_eq!(n.source_format(), Some(SourceFormat::Yuyv));
        let text = n.to_string();
        assert!(text.contains("Y16  -> YUYV"), "{text}");
        assert!(text.contains("1300x1000 -> 1280x960"), "{text}");
    }

    #[test]
    fn unsettable_rate_and_unknown_format_are_reported() {
        let n = Negotiation::between(
            request(SourceFormat::Grey, 640, 480, Some(30)),
            mode(b"BA81", 640, 480, 640, None),
        );
        assert_eq!(n.source_format(), None);
        assert!(n.adjustments.contains(&Adjustment::Interval {
            requested: FrameInterval::from_fps(30),
            got: None
        }));
        // No rate asked for: the driver's rate is not an adjustment.
        let n = Negotiation::between(
            request(SourceFormat::Grey, 640, 480, None),
            mode(b"GREY", 640, 480, 640, Some(FrameInterval::from_fps(25))),
        );
        assert!(n.is_exact());
    }

    #[test]
    fn fourcc_round_trips_and_prints() {
        for f in SourceFormat::ALL {
            assert_eq!(
                SourceFormat::from_fourcc(FourCc::from_u32(f.fourcc().to_u32())),
                Some(f)
            );
        }
        // V4L2_PIX_FMT_GREY is v4l2_fourcc('G','R','E','Y') = 0x59455247.
        assert_eq!(SourceFormat::Grey.fourcc().to_u32(), 0x5945_5247);
        assert_eq!(FourCc([b'A', 0, b'B', b'C']).to_string(), "A\\x00BC");
    }

    #[test]
    fn layout_checks_catch_short_strides_and_buffers() {
        let ok = mode(b"YUYV", 640, 480, 1280, None);
        assert_eq!(ok.check_layout(SourceFormat::Yuyv), Ok(()));
        let short = mode(b"YUYV", 640, 480, 640, None);
        assert!(matches!(
            short.check_layout(SourceFormat::Yuyv),
            Err(ModeError::StrideTooSmall { needed: 1280, .. })
        ));
        let mut small = ok;
        small.size_image = 1000;
        assert!(matches!(
            small.check_layout(SourceFormat::Yuyv),
            Err(ModeError::ImageTooSmall { .. })
        ));
        let empty = mode(b"MJPG", 0, 480, 0, None);
        assert!(matches!(
            empty.check_layout(SourceFormat::Mjpeg),
            Err(ModeError::Empty { .. })
        ));
        assert_eq!(
            mode(b"MJPG", 640, 480, 0, None).check_layout(SourceFormat::Mjpeg),
            Ok(())
        );
    }

    #[test]
    fn offered_formats() {
        let offered = [FourCc(*b"YUYV"), FourCc(*b"MJPG")];
        assert!(is_offered(SourceFormat::Yuyv, &offered));
        assert!(!is_offered(SourceFormat::Grey, &offered));
    }
}

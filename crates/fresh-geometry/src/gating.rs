//! Boxes, IoU, and the temporal gating of the FRESH paper's Alg. 1 ("Event-based object
//! detection extension"): a detection is kept when its score exceeds 0.98 and its IoU
//! with the last good box exceeds 0.6; otherwise the last good box and score are reused.

use crate::error::{Result, check_finite, invalid};

/// An axis-aligned box `[x1, y1, x2, y2]` in pixels.
pub type BoxXyxy = [f64; 4];

/// Intersection over union of two boxes (0 when both are empty).
pub fn iou(a: &BoxXyxy, b: &BoxXyxy) -> f64 {
    let area = |r: &BoxXyxy| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Length of a box's diagonal, px.
pub fn diagonal(b: &BoxXyxy) -> f64 {
    (b[2] - b[0]).hypot(b[3] - b[1])
}

pub(crate) fn check_box(argument: &'static str, b: &BoxXyxy) -> Result<()> {
    check_finite(argument, b.iter())?;
    if b[2] < b[0] || b[3] < b[1] {
        return Err(invalid(
            argument,
            format!("{b:?}"),
            "needs x2 ≥ x1 and y2 ≥ y1",
        ));
    }
    Ok(())
}

/// Options of [`BoxGate`]; `Default` holds Alg. 1's thresholds.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct BoxGateOptions {
    /// A detection is "good" only with a score strictly above this (paper: 0.98).
    pub score_threshold: f64,
    /// … and an IoU with the last good box strictly above this (paper: 0.6).
    pub iou_threshold: f64,
}

impl Default for BoxGateOptions {
    fn default() -> Self {
        Self {
            score_threshold: 0.98,
            iou_threshold: 0.6,
        }
    }
}

/// Where a gated box came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum GateSource {
    /// The first frame's detection (Alg. 1's initialisation).
    Initial,
    /// The detector's box of this frame passed the gate.
    Accepted,
    /// The gate failed: the last good box and score were reused.
    Reused,
    /// The fallback channel's (RGB detector's) box, used while the main detector had
    /// not yet produced a strong detection.
    Fallback,
}

impl GateSource {
    /// Lower-case name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Initial => "initial",
            Self::Accepted => "accepted",
            Self::Reused => "reused",
            Self::Fallback => "fallback",
        }
    }
}

/// The box a frame ends up with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GatedBox {
    /// The box.
    pub bbox: BoxXyxy,
    /// Its score.
    pub score: f64,
    /// Where it came from.
    pub source: GateSource,
}

/// Alg. 1 as a state machine, fed one frame at a time.
///
/// Without a fallback it is exactly Alg. 1: the first detection initialises the last
/// good box whatever its score. With a fallback detection (the RGB detector) the gate
/// has a warm-up phase: until the main (event) detector gives a detection scoring above
/// `score_threshold`, a fallback detection with a higher score than the event one is
/// used and stored as the last good box; the first strong event detection ends the
/// warm-up and is accepted as is.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxGate {
    options: BoxGateOptions,
    last_good: Option<(BoxXyxy, f64)>,
    warm: bool,
}

impl BoxGate {
    /// A gate with no history.
    pub fn new(options: BoxGateOptions) -> Result<Self> {
        for (name, v) in [
            ("score_threshold", options.score_threshold),
            ("iou_threshold", options.iou_threshold),
        ] {
            if !v.is_finite() {
                return Err(invalid(name, v, "must be finite"));
            }
        }
        Ok(Self {
            options,
            last_good: None,
            warm: false,
        })
    }

    /// The last good box and score, if any.
    pub fn last_good(&self) -> Option<(BoxXyxy, f64)> {
        self.last_good
    }

    /// Forgets the history (a new sequence).
    pub fn reset(&mut self) {
        self.last_good = None;
        self.warm = false;
    }

    /// Gates one frame's detection; `fallback` is the other channel's detection, if any.
    pub fn update(
        &mut self,
        bbox: BoxXyxy,
        score: f64,
        fallback: Option<(BoxXyxy, f64)>,
    ) -> Result<GatedBox> {
        check_box("bbox", &bbox)?;
        check_finite("score", [score].iter())?;
        if let Some((fb, fs)) = &fallback {
            check_box("fallback_bbox", fb)?;
            check_finite("fallback_score", [*fs].iter())?;
        }
        let strong = score > self.options.score_threshold;
        if !self.warm {
            if strong && fallback.is_some() {
                self.warm = true;
                self.last_good = Some((bbox, score));
                return Ok(GatedBox {
                    bbox,
                    score,
                    source: GateSource::Accepted,
                });
            }
            if let Some((fb, fs)) = fallback {
                if fs > score {
                    self.last_good = Some((fb, fs));
                    return Ok(GatedBox {
                        bbox: fb,
                        score: fs,
                        source: GateSource::Fallback,
                    });
                }
            }
        }
        let Some((last_box, last_score)) = self.last_good else {
            // Alg. 1 line 1: initialise from the first frame.
            self.last_good = Some((bbox, score));
            self.warm = fallback.is_none() || strong;
            return Ok(GatedBox {
                bbox,
                score,
                source: GateSource::Initial,
            });
        };
        if strong && iou(&bbox, &last_box) > self.options.iou_threshold {
            self.last_good = Some((bbox, score));
            self.warm = true;
            Ok(GatedBox {
                bbox,
                score,
                source: GateSource::Accepted,
            })
        } else {
            Ok(GatedBox {
                bbox: last_box,
                score: last_score,
                source: GateSource::Reused,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_basics() {
        assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[0.0, 0.0, 2.0, 2.0]), 1.0);
        assert!((iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
    }

    #[test]
    fn algorithm_one() {
        let mut g = BoxGate::new(BoxGateOptions::default()).expect("valid");
        let a = [0.0, 0.0, 10.0, 10.0];
        assert_eq!(
            g.update(a, 0.5, None).expect("ok").source,
            GateSource::Initial
        );
        // weak score: reuse
        let r = g.update([0.0, 0.0, 10.0, 11.0], 0.9, None).expect("ok");
        assert_eq!((r.source, r.bbox, r.score), (GateSource::Reused, a, 0.5));
        // strong, overlapping: accept
        let b = [0.5, 0.0, 10.5, 10.0];
        assert_eq!(
            g.update(b, 0.99, None).expect("ok").source,
            GateSource::Accepted
        );
        // strong but jumped away: reuse b
        let r = g.update([50.0, 50.0, 60.0, 60.0], 0.999, None).expect("ok");
        assert_eq!((r.source, r.bbox), (GateSource::Reused, b));
    }

    #[test]
    fn fallback_at_start() {
        let mut g = BoxGate::new(BoxGateOptions::default()).expect("valid");
        let rgb = [0.0, 0.0, 10.0, 10.0];
        let r = g
            .update([40.0, 40.0, 45.0, 45.0], 0.3, Some((rgb, 0.99)))
            .expect("ok");
        assert_eq!((r.source, r.bbox), (GateSource::Fallback, rgb));
        let ev = [1.0, 1.0, 11.0, 11.0];
        let r = g.update(ev, 0.995, Some((rgb, 0.99))).expect("ok");
        assert_eq!(r.source, GateSource::Accepted);
        let r = g
            .update([1.0, 1.0, 11.0, 11.0], 0.5, Some((rgb, 0.99)))
            .expect("ok");
        assert_eq!((r.source, r.bbox), (GateSource::Reused, ev));
    }
}

//! The in-memory event record shared by every decoder, writer and frame builder.

/// One change-detection event of an event camera.
///
/// The layout is `#[repr(C)]` with explicit padding so that it is bit-identical to the
/// NumPy structured dtype `[('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', 'u1')]` with
/// `align=True` (itemsize 16): Python hands arrays of it to Rust without copying.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Event {
    /// Timestamp in microseconds on the sensor clock.
    pub t_us: i64,
    /// Column in pixels, 0 at the left.
    pub x: u16,
    /// Row in pixels, 0 at the top.
    pub y: u16,
    /// Polarity: 1 = brighter (ON), 0 = darker (OFF).
    pub p: u8,
    /// Padding to 16 bytes; always zero.
    pub _pad: [u8; 3],
}

impl Event {
    /// Builds an event; any non-zero `p` is stored as 1.
    #[inline]
    pub const fn new(t_us: i64, x: u16, y: u16, p: u8) -> Self {
        Self {
            t_us,
            x,
            y,
            p: (p != 0) as u8,
            _pad: [0; 3],
        }
    }
}

/// An external trigger edge (Prophesee EXT_TRIGGER, iniVation trigger stream).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Trigger {
    /// Timestamp in microseconds on the sensor clock.
    pub t_us: i64,
    /// Trigger channel id.
    pub id: u8,
    /// Edge value: 1 = rising, 0 = falling.
    pub value: u8,
    /// Padding to 16 bytes; always zero.
    pub _pad: [u8; 6],
}

impl Trigger {
    /// Builds a trigger edge.
    #[inline]
    pub const fn new(t_us: i64, id: u8, value: u8) -> Self {
        Self {
            t_us,
            id,
            value: (value != 0) as u8,
            _pad: [0; 6],
        }
    }
}

/// Sensor geometry in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SensorSize {
    /// Width in pixels (number of columns).
    pub width: u16,
    /// Height in pixels (number of rows).
    pub height: u16,
}

impl SensorSize {
    /// Builds a sensor size.
    pub const fn new(width: u16, height: u16) -> Self {
        Self { width, height }
    }

    /// Whether an event lies inside the sensor.
    #[inline]
    pub const fn contains(&self, x: u16, y: u16) -> bool {
        x < self.width && y < self.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_matches_numpy_aligned_dtype() {
        assert_eq!(std::mem::size_of::<Event>(), 16);
        assert_eq!(std::mem::align_of::<Event>(), 8);
        assert_eq!(std::mem::offset_of!(Event, t_us), 0);
        assert_eq!(std::mem::offset_of!(Event, x), 8);
        assert_eq!(std::mem::offset_of!(Event, y), 10);
        assert_eq!(std::mem::offset_of!(Event, p), 12);
        assert_eq!(std::mem::size_of::<Trigger>(), 16);
    }

    #[test]
    fn polarity_is_normalised() {
        assert_eq!(Event::new(0, 0, 0, 7).p, 1);
        assert_eq!(Event::new(0, 0, 0, 0).p, 0);
    }
}

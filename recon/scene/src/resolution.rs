//! Image sizes, named so that width and height cannot be swapped.

use std::fmt;

/// An image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Resolution {
    pub width: u32,
    pub height: u32,
}

impl Resolution {
    /// A size from its width and height.
    pub const fn new(width: u32, height: u32) -> Self {
        Self { width, height }
    }

    /// The official configs' `(height, width)` order, as `image_size` stores it.
    pub fn from_hw((h, w): (usize, usize)) -> Self {
        Self { width: w as u32, height: h as u32 }
    }

    /// True when either side is zero.
    pub fn is_empty(self) -> bool {
        self.width == 0 || self.height == 0
    }
}

impl fmt::Display for Resolution {
    /// `WxH`, the way sizes are printed to users.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn height_first_configs_convert_to_named_sides() {
        let r = Resolution::from_hw((64, 96));
        assert_eq!((r.width, r.height), (96, 64));
        assert_eq!(r.to_string(), "96x64");
        assert!(Resolution::new(0, 3).is_empty() && !r.is_empty());
    }
}

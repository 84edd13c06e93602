//! IncVGGT's input side (its Sec. 3.1): register a short window of frames to its
//! first frame and fuse them into one composite view before tokenisation, so the
//! token count follows the covered area rather than the number of frames.
//!
//! The pipeline, one module per stage:
//! - `features`: FAST-9 corners spread over the frame, 256-bit BRIEF descriptors;
//! - `matching`: two nearest neighbours by Hamming distance, Lowe's ratio test, cross-check;
//! - `homography`: normalised DLT inside RANSAC, least-squares refit on the inliers;
//! - `registration`: `H_{i->i-1}` for adjacent frames, with the checks that reject a fit;
//! - `canvas`: band-limited canvas, normalised span, feathering (later frames overwrite),
//!   trimming, small-radius inpainting, crop to the reference height;
//! - `window`: the streaming compositor, cumulative warps `H_{i->0} = H_{1->0} ... H_{i->i-1}`,
//!   the span gate with recursive bisection sharing the middle frame.
//!
//! A composite enters a model as one view: the reference camera with the principal point
//! moved by the canvas offset and the canvas as its image. That is exact when the camera
//! only rotates (or the scene is a plane) and approximate under parallax.

pub mod canvas;
pub mod features;
pub mod homography;
pub mod matching;
pub mod registration;
pub mod synthetic;
pub mod window;

pub use canvas::{CanvasOptions, CompositeImage};
pub use homography::Homography;
pub use registration::{PairFit, RegistrationError, RegistrationOptions};
pub use window::{tokens, Composite, CompositeOptions, Compositor, PairRecord, WindowEnd, WindowRecord};

//! A prepared scene as the model's inputs: cameras in the normalised frame
//! as `ViewCamera`s and images as `[n, 3, H, W]` tensors.

use candle_core::{Device, Tensor};
use image::Rgb32FImage;
use ttt_datasets::prepare::{PreparedScene, PreparedView};
use ttt_model::ViewCamera;
use ttt_scene::Camera;

/// The model's view of a `PreparedScene` (kept out of `ttt-datasets`, which knows no model).
pub trait ModelInputs {
    /// The model's camera for a view of the original world (normalised frame).
    fn view_camera(&self, cam: &Camera) -> ViewCamera;
    /// Input cameras as the model sees them.
    fn input_cameras(&self) -> Vec<ViewCamera>;
    /// Virtual-view cameras (normalised frame).
    fn virtual_cameras(&self) -> Vec<ViewCamera>;
    /// Input images `[v, 3, H, W]`.
    fn input_images(&self, device: &Device) -> candle_core::Result<Tensor>;
}

impl ModelInputs for PreparedScene {
    fn view_camera(&self, cam: &Camera) -> ViewCamera {
        ViewCamera::from_camera(&self.transform.camera_to_normalized(cam))
    }

    fn input_cameras(&self) -> Vec<ViewCamera> {
        self.inputs.iter().map(|v| self.view_camera(&v.camera)).collect()
    }

    fn virtual_cameras(&self) -> Vec<ViewCamera> {
        self.virtual_of.iter().map(|&i| self.view_camera(&self.inputs[i].camera)).collect()
    }

    fn input_images(&self, device: &Device) -> candle_core::Result<Tensor> {
        images_tensor(&self.inputs, device)
    }
}

/// Views' images as one `[n, 3, H, W]` tensor.
pub fn images_tensor(views: &[PreparedView], device: &Device) -> candle_core::Result<Tensor> {
    let per: Vec<Tensor> = views.iter().map(|v| rgb_tensor(&v.rgb, device)).collect::<candle_core::Result<_>>()?;
    Tensor::stack(&per, 0)
}

/// `[H, W, 3]` from an interleaved RGB image (the layout the rasterizer op renders).
pub fn hwc_tensor(img: &Rgb32FImage, device: &Device) -> candle_core::Result<Tensor> {
    let (w, h) = img.dimensions();
    Tensor::from_vec(img.as_raw().clone(), (h as usize, w as usize, 3), device)
}

/// `[3, H, W]` from an interleaved RGB image.
pub fn rgb_tensor(img: &Rgb32FImage, device: &Device) -> candle_core::Result<Tensor> {
    hwc_tensor(img, device)?.permute((2, 0, 1))?.contiguous()
}

//! A wgpu device of our own, for offscreen rendering and tests.

/// The GPU path failed: no adapter, no device, or a scene that does not fit.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no graphics adapter found ({0}); on Linux install a Vulkan driver (mesa-vulkan-drivers for lavapipe)")]
    NoAdapter(String),
    #[error("could not open the graphics device: {0}")]
    Device(String),
    #[error("the scene needs a {needed}-byte buffer but this device allows {allowed} bytes")]
    TooLarge { needed: u64, allowed: u64 },
    #[error("{0} Gaussians exceed what one projection dispatch covers (16,776,960)")]
    TooMany(usize),
    #[error(
        "a triplane of {channels} channels and {hidden} hidden units is wider than the GPU renderer takes (64, 128)"
    )]
    FieldTooWide { channels: usize, hidden: usize },
    #[error("reading the rendered image back failed: {0}")]
    Readback(String),
}

/// A device and queue opened by ttt-studio itself (not egui's).
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter_info: wgpu::AdapterInfo,
}

/// The features the renderer uses when the adapter has them.
pub fn wanted_features(adapter: &wgpu::Adapter) -> wgpu::Features {
    adapter.features() & wgpu::Features::FLOAT32_BLENDABLE
}

/// Limits to request: the adapter's own buffer limits, so large scenes fit.
pub fn wanted_limits(adapter: &wgpu::Adapter, base: wgpu::Limits) -> wgpu::Limits {
    let a = adapter.limits();
    wgpu::Limits {
        max_storage_buffer_binding_size: a.max_storage_buffer_binding_size,
        max_buffer_size: a.max_buffer_size,
        max_texture_dimension_2d: a
            .max_texture_dimension_2d
            .max(base.max_texture_dimension_2d)
            .min(a.max_texture_dimension_2d),
        ..base
    }
}

impl GpuContext {
    /// Opens the best available adapter without a window (lavapipe on a machine without a GPU).
    pub fn headless() -> Result<Self, GpuError> {
        pollster::block_on(async {
            let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
            let adapter = instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    ..Default::default()
                })
                .await
                .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
            let adapter_info = adapter.get_info();
            tracing::info!(adapter = %adapter_info.name, backend = ?adapter_info.backend, "opened adapter");
            let (device, queue) = adapter
                .request_device(&wgpu::DeviceDescriptor {
                    label: Some("ttt-studio offscreen"),
                    required_features: wanted_features(&adapter),
                    required_limits: wanted_limits(&adapter, wgpu::Limits::default()),
                    ..Default::default()
                })
                .await
                .map_err(|e| GpuError::Device(e.to_string()))?;
            Ok(Self { device, queue, adapter_info })
        })
    }
}

//! The triplane field on the GPU: one compute pass ray-marches every pixel
//! (`shaders/field.wgsl`, the CPU reference's sampling and maths, fixed
//! midpoints) into premultiplied RGB and alpha; offscreen it is read back,
//! in the viewer it feeds the same blit as the splats.

use bytemuck::{Pod, Zeroable};
use ttt_scene::triplane::TriplaneField;
use ttt_scene::Camera;
use wgpu::util::DeviceExt;

use super::{GpuContext, GpuError};

/// Uniforms, laid out as `FieldFrame` in field.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FieldUniform {
    c2w: [f32; 16],
    intrinsics: [f32; 4],
    background_extent: [f32; 4],
    width: u32,
    height: u32,
    resolution: u32,
    channels: u32,
    hidden: u32,
    samples: u32,
    sample_begin: u32,
    sample_end: u32,
    shell: [f32; 4],
    shell_samples: u32,
    pad: [u32; 3],
}

/// Inner-loop iterations one pass may spend per pixel (llvmpipe ends a loop after 65,535).
const ITERATIONS_PER_PASS: usize = 32_768;

/// Most channels and hidden units the shader's fixed arrays hold.
pub const MAX_FIELD_CHANNELS: usize = 64;
pub const MAX_FIELD_HIDDEN: usize = 128;

/// The field's buffers and the pipeline that renders it.
pub struct FieldRenderer {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    field: Option<(wgpu::Buffer, wgpu::Buffer, TriplaneShapeGpu)>,
    output: Option<(wgpu::Buffer, [u32; 2])>,
}

#[derive(Clone, Copy)]
struct TriplaneShapeGpu {
    resolution: u32,
    channels: u32,
    hidden: u32,
    extent: f32,
    shell: f32,
}

fn storage(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl FieldRenderer {
    /// Creates the pipeline.
    pub fn new(device: &wgpu::Device) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("field"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shaders/field.wgsl").into()),
        });
        let uniform = wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("field"),
            entries: &[uniform, storage(1, true), storage(2, true), storage(3, false)],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("field"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("field"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some("render_field"),
            compilation_options: Default::default(),
            cache: None,
        });
        Self { pipeline, layout, field: None, output: None }
    }

    /// Uploads `field` (replacing the last one).
    pub fn set_field(&mut self, device: &wgpu::Device, field: &TriplaneField) -> Result<(), GpuError> {
        if field.channels > MAX_FIELD_CHANNELS || field.mlp.hidden > MAX_FIELD_HIDDEN {
            return Err(GpuError::FieldTooWide { channels: field.channels, hidden: field.mlp.hidden });
        }
        let m = &field.mlp;
        let mlp = [&m.b1[..], &m.w2, &m.b2, &field.w1_by_channel()].concat();
        let buffer = |label: &str, data: &[f32]| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(data),
                usage: wgpu::BufferUsages::STORAGE,
            })
        };
        let shape = TriplaneShapeGpu {
            resolution: field.resolution as u32,
            channels: field.channels as u32,
            hidden: m.hidden as u32,
            extent: field.extent,
            shell: field.shell,
        };
        self.field = Some((buffer("field planes", &field.planes), buffer("field mlp", &mlp), shape));
        Ok(())
    }

    /// Records the render of the field from `camera` with `samples` per ray in the box and
    /// `shell_samples` beyond it (a field with a shell); the result (premultiplied RGB,
    /// alpha) is [`FieldRenderer::output`]. Nothing without a field.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        camera: &Camera,
        samples: u32,
        shell_samples: u32,
        background: [f32; 3],
    ) {
        let Some((planes, mlp, shape)) = &self.field else { return };
        let size = [camera.width, camera.height];
        if self.output.as_ref().is_none_or(|(_, s)| *s != size) {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("field output"),
                size: (16 * size[0].max(1) * size[1].max(1)) as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            self.output = Some((buffer, size));
        }
        let Some((output, _)) = &self.output else { return };
        let k = camera.intrinsics;
        let samples = samples.max(1);
        let shell_samples = if shape.shell > 0.0 { shell_samples } else { 0 };
        let total = samples + shell_samples;
        let per_pass = (ITERATIONS_PER_PASS / (shape.channels * shape.hidden).max(1) as usize).max(1) as u32;
        let mut begin = 0;
        while begin < total {
            let end = (begin + per_pass).min(total);
            let uniform = FieldUniform {
                c2w: camera.c2w().to_cols_array(),
                intrinsics: [k.fx, k.fy, k.cx, k.cy],
                background_extent: [background[0], background[1], background[2], shape.extent],
                width: size[0],
                height: size[1],
                resolution: shape.resolution,
                channels: shape.channels,
                hidden: shape.hidden,
                samples,
                sample_begin: begin,
                sample_end: end,
                shell: [shape.shell, ttt_scene::triplane::SHELL_REACH, 0.0, 0.0],
                shell_samples,
                pad: [0; 3],
            };
            let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("field frame"),
                contents: bytemuck::bytes_of(&uniform),
                usage: wgpu::BufferUsages::UNIFORM,
            });
            let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("field"),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: planes.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 2, resource: mlp.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 3, resource: output.as_entire_binding() },
                ],
            });
            let mut pass = encoder
                .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("field"), timestamp_writes: None });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(size[0].div_ceil(8), size[1].div_ceil(8), 1);
            drop(pass);
            begin = end;
        }
    }

    /// The last render's buffer: `[H * W]` premultiplied RGBA (f32).
    pub fn output(&self) -> Option<&wgpu::Buffer> {
        self.output.as_ref().map(|(b, _)| b)
    }
}

/// Renders `field` from `camera` on the context's device and reads it back composited on
/// `background`: row-major RGB.
pub fn render_field_offscreen(
    ctx: &GpuContext,
    field: &TriplaneField,
    camera: &Camera,
    samples: u32,
    shell_samples: u32,
    background: [f32; 3],
) -> Result<Vec<[f32; 3]>, GpuError> {
    let mut renderer = FieldRenderer::new(&ctx.device);
    renderer.set_field(&ctx.device, field)?;
    let mut encoder =
        ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("field offscreen") });
    renderer.prepare(&ctx.device, &mut encoder, camera, samples, shell_samples, background);
    let output = renderer.output().expect("prepare creates the output");
    let size = output.size();
    let readback = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("field readback"),
        size,
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    encoder.copy_buffer_to_buffer(output, 0, &readback, 0, size);
    ctx.queue.submit([encoder.finish()]);
    let data = super::offscreen::map_read(ctx, &readback)?;
    let rgba: &[f32] = bytemuck::cast_slice(&data);
    let n = (camera.width * camera.height) as usize;
    Ok(rgba[..4 * n].chunks_exact(4).map(|p| [0, 1, 2].map(|c| p[c] + (1.0 - p[3]) * background[c])).collect())
}

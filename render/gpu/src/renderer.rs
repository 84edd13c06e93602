//! `SplatRenderer`: pipelines, scene buffers and the accumulation texture.

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;
use ttt_scene::{Camera, GaussianSet};
use wgpu::util::DeviceExt;

use super::GpuError;
use ttt_raster::consts::{FAR_PLANE, NEAR_PLANE};
use ttt_raster::RenderSettings;

const COMMON: &str = include_str!("shaders/common.wgsl");

/// Per-frame uniforms, laid out as `Frame` in common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FrameUniform {
    w2c: [f32; 16],
    intrinsics: [f32; 4],
    cam_pos: [f32; 4],
    width: u32,
    height: u32,
    sh_degree: u32,
    sh_coeffs: u32,
    count: u32,
    _pad: [u32; 3],
}

/// Blit uniforms, laid out as `Blit` in blit.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BlitUniform {
    background: [f32; 4],
    srgb_target: u32,
    _pad: [u32; 3],
}

/// Per-Gaussian record, laid out as `Gaussian` in project.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GpuGaussian {
    mean_opacity: [f32; 4],
    log_scale: [f32; 4],
    quat: [f32; 4],
}

/// Bytes of one `Splat2D`.
const SPLAT2D_BYTES: u64 = 64;

struct GpuScene {
    gaussians: wgpu::Buffer,
    sh: wgpu::Buffer,
    splats: wgpu::Buffer,
    order: wgpu::Buffer,
    /// Centres kept on the CPU for the depth sort.
    means: Vec<[f32; 3]>,
    sh_degree: u32,
    sh_coeffs: u32,
}

struct Accum {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    size: [u32; 2],
}

/// Renders a `GaussianSet` with wgpu; see the module docs of `gpu` for the design.
pub struct SplatRenderer {
    project: wgpu::ComputePipeline,
    project_layout: wgpu::BindGroupLayout,
    splat: wgpu::RenderPipeline,
    splat_layout: wgpu::BindGroupLayout,
    blit: Option<(wgpu::RenderPipeline, bool)>,
    blit_layout: wgpu::BindGroupLayout,
    accum_format: wgpu::TextureFormat,
    frame: wgpu::Buffer,
    blit_uniform: wgpu::Buffer,
    scene: Option<GpuScene>,
    accum: Option<Accum>,
    blit_group: Option<wgpu::BindGroup>,
    /// Instances drawn in the last `prepare`.
    instances: u32,
    /// The camera of the last depth sort, to skip re-sorting a still view.
    sorted_for: Option<[f32; 16]>,
}

fn storage_entry(binding: u32, read_only: bool, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn uniform_entry(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn shader(device: &wgpu::Device, label: &str, body: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(format!("{COMMON}\n{body}").into()),
    })
}

impl SplatRenderer {
    /// Creates the pipelines. `target_format` is the format `paint` draws into
    /// (egui's); `None` for offscreen-only use.
    pub fn new(device: &wgpu::Device, target_format: Option<wgpu::TextureFormat>) -> Self {
        let vs_fs = wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT;
        let project_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("project"),
            entries: &[
                uniform_entry(0, wgpu::ShaderStages::COMPUTE),
                storage_entry(1, true, wgpu::ShaderStages::COMPUTE),
                storage_entry(2, true, wgpu::ShaderStages::COMPUTE),
                storage_entry(3, false, wgpu::ShaderStages::COMPUTE),
            ],
        });
        let project_module = shader(device, "project.wgsl", include_str!("shaders/project.wgsl"));
        let project = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("project"),
            layout: Some(&device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("project"),
                bind_group_layouts: &[Some(&project_layout)],
                immediate_size: 0,
            })),
            module: &project_module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });

        // Float32 blending keeps the accumulation as exact as the CPU's; half floats otherwise.
        let accum_format = if device.features().contains(wgpu::Features::FLOAT32_BLENDABLE) {
            wgpu::TextureFormat::Rgba32Float
        } else {
            wgpu::TextureFormat::Rgba16Float
        };
        let splat_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("splat"),
            entries: &[uniform_entry(0, vs_fs), storage_entry(1, true, vs_fs), storage_entry(2, true, vs_fs)],
        });
        let splat_module = shader(device, "splat.wgsl", include_str!("shaders/splat.wgsl"));
        let under = wgpu::BlendComponent {
            src_factor: wgpu::BlendFactor::OneMinusDstAlpha,
            dst_factor: wgpu::BlendFactor::One,
            operation: wgpu::BlendOperation::Add,
        };
        let splat = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("splat"),
            layout: Some(&device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("splat"),
                bind_group_layouts: &[Some(&splat_layout)],
                immediate_size: 0,
            })),
            vertex: wgpu::VertexState {
                module: &splat_module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &splat_module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: accum_format,
                    blend: Some(wgpu::BlendState { color: under, alpha: under }),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });

        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("blit"),
            entries: &[
                uniform_entry(0, wgpu::ShaderStages::FRAGMENT),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let blit = target_format.map(|format| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("blit.wgsl"),
                source: wgpu::ShaderSource::Wgsl(include_str!("shaders/blit.wgsl").into()),
            });
            let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("blit"),
                layout: Some(&device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("blit"),
                    bind_group_layouts: &[Some(&blit_layout)],
                    immediate_size: 0,
                })),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            });
            (pipeline, format.is_srgb())
        });

        let frame = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let blit_uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("blit"),
            size: std::mem::size_of::<BlitUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            project,
            project_layout,
            splat,
            splat_layout,
            blit,
            blit_layout,
            accum_format,
            frame,
            blit_uniform,
            scene: None,
            accum: None,
            blit_group: None,
            instances: 0,
            sorted_for: None,
        }
    }

    /// The format of the accumulation texture (Rgba32Float when blendable, else Rgba16Float).
    pub fn accum_format(&self) -> wgpu::TextureFormat {
        self.accum_format
    }

    /// The accumulation texture of the last `prepare`: premultiplied RGB and alpha.
    pub fn accum_texture(&self) -> Option<&wgpu::Texture> {
        self.accum.as_ref().map(|a| &a.texture)
    }

    /// Uploads a scene, replacing the previous one.
    pub fn set_scene(&mut self, device: &wgpu::Device, set: &GaussianSet) -> Result<(), GpuError> {
        let _span = tracing::info_span!("upload_scene", gaussians = set.len()).entered();
        let n = set.len();
        let k = set.coeffs_per_channel() as u32;
        let limits = device.limits();
        let allowed = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        if n > 65_535 * 256 {
            return Err(GpuError::TooMany(n));
        }
        let needed = (n as u64 * k as u64 * 12).max(n as u64 * SPLAT2D_BYTES);
        if needed > allowed {
            return Err(GpuError::TooLarge { needed, allowed });
        }
        let records: Vec<GpuGaussian> = (0..n)
            .map(|i| {
                let [x, y, z] = set.means[i];
                let [a, b, c] = set.log_scales[i];
                GpuGaussian {
                    mean_opacity: [x, y, z, set.opacity_logits[i]],
                    log_scale: [a, b, c, 0.0],
                    quat: set.rotations[i],
                }
            })
            .collect();
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        // Storage bindings may not be empty: pad to at least one record.
        let padded = |bytes: &[u8], min: usize| {
            let mut v = bytes.to_vec();
            v.resize(v.len().max(min), 0);
            v
        };
        let gaussians = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("gaussians"),
            contents: &padded(bytemuck::cast_slice(&records), 48),
            usage: storage,
        });
        let sh = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("sh"),
            contents: &padded(bytemuck::cast_slice(&set.sh), 16),
            usage: storage,
        });
        let splats = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("splats"),
            size: (n.max(1) as u64) * SPLAT2D_BYTES,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let order = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("order"),
            size: (n.max(1) as u64) * 4,
            usage: storage,
            mapped_at_creation: false,
        });
        self.scene = Some(GpuScene {
            gaussians,
            sh,
            splats,
            order,
            means: set.means.clone(),
            sh_degree: set.sh_degree,
            sh_coeffs: k,
        });
        self.sorted_for = None;
        Ok(())
    }

    /// Drops the scene.
    pub fn clear_scene(&mut self) {
        self.scene = None;
        self.instances = 0;
    }

    fn ensure_accum(&mut self, device: &wgpu::Device, size: [u32; 2]) {
        if self.accum.as_ref().is_some_and(|a| a.size == size) {
            return;
        }
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("accum"),
            size: wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: self.accum_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        self.blit_group = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("blit"),
            layout: &self.blit_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: self.blit_uniform.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&view) },
            ],
        }));
        self.accum = Some(Accum { texture, view, size });
    }

    /// Sorts the Gaussians in front of the camera by view depth, nearest first.
    fn depth_order(means: &[[f32; 3]], camera: &Camera) -> Vec<u32> {
        let row = camera.w2c.row(2);
        let mut keyed: Vec<(u32, u32)> = means
            .par_iter()
            .enumerate()
            .filter_map(|(i, m)| {
                let z = row.x * m[0] + row.y * m[1] + row.z * m[2] + row.w;
                (z > NEAR_PLANE && z < FAR_PLANE).then_some((z.to_bits(), i as u32))
            })
            .collect();
        keyed.par_sort_unstable();
        keyed.into_iter().map(|(_, i)| i).collect()
    }

    /// Records the projection and splatting of the current scene into the
    /// accumulation texture, sized to `camera`.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        camera: &Camera,
        settings: &RenderSettings,
    ) {
        let _span = tracing::debug_span!("render_gpu", w = camera.width, h = camera.height).entered();
        self.ensure_accum(device, [camera.width.max(1), camera.height.max(1)]);
        let bg = settings.background;
        queue.write_buffer(
            &self.blit_uniform,
            0,
            bytemuck::bytes_of(&BlitUniform {
                background: [bg[0], bg[1], bg[2], 1.0],
                srgb_target: self.blit.as_ref().is_some_and(|b| b.1) as u32,
                _pad: [0; 3],
            }),
        );
        let accum = self.accum.as_ref().expect("ensured above");
        let mut clear_only = true;
        if let Some(scene) = &self.scene {
            let k = camera.intrinsics;
            let c = camera.center();
            let frame = FrameUniform {
                w2c: camera.w2c.to_cols_array(),
                intrinsics: [k.fx, k.fy, k.cx, k.cy],
                cam_pos: [c.x, c.y, c.z, 1.0],
                width: camera.width,
                height: camera.height,
                sh_degree: scene.sh_degree.min(settings.sh_degree_cap),
                sh_coeffs: scene.sh_coeffs,
                count: scene.means.len() as u32,
                _pad: [0; 3],
            };
            queue.write_buffer(&self.frame, 0, bytemuck::bytes_of(&frame));
            let key = camera.w2c.to_cols_array();
            if self.sorted_for != Some(key) {
                let order = Self::depth_order(&scene.means, camera);
                if !order.is_empty() {
                    queue.write_buffer(&scene.order, 0, bytemuck::cast_slice(&order));
                }
                self.instances = order.len() as u32;
                self.sorted_for = Some(key);
            }
            if !scene.means.is_empty() {
                clear_only = false;
                let project_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("project"),
                    layout: &self.project_layout,
                    entries: &[
                        wgpu::BindGroupEntry { binding: 0, resource: self.frame.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: scene.gaussians.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: scene.sh.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 3, resource: scene.splats.as_entire_binding() },
                    ],
                });
                let splat_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("splat"),
                    layout: &self.splat_layout,
                    entries: &[
                        wgpu::BindGroupEntry { binding: 0, resource: self.frame.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: scene.splats.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: scene.order.as_entire_binding() },
                    ],
                });
                {
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("project"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(&self.project);
                    pass.set_bind_group(0, &project_group, &[]);
                    pass.dispatch_workgroups((scene.means.len() as u32).div_ceil(256), 1, 1);
                }
                let mut pass = begin_accum_pass(encoder, &accum.view);
                pass.set_pipeline(&self.splat);
                pass.set_bind_group(0, &splat_group, &[]);
                pass.draw(0..6, 0..self.instances);
            }
        }
        if clear_only {
            begin_accum_pass(encoder, &accum.view);
        }
    }

    /// Draws the last `prepare`'s image over the background into the current
    /// render pass (whose viewport egui sets to the widget's rectangle).
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>) {
        if let (Some((pipeline, _)), Some(group)) = (&self.blit, &self.blit_group) {
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, group, &[]);
            pass.draw(0..3, 0..1);
        }
    }
}

fn begin_accum_pass<'e>(encoder: &'e mut wgpu::CommandEncoder, view: &wgpu::TextureView) -> wgpu::RenderPass<'e> {
    encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("splats"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view,
            depth_slice: None,
            resolve_target: None,
            ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT), store: wgpu::StoreOp::Store },
        })],
        depth_stencil_attachment: None,
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    })
}

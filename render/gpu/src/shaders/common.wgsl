// Shared by project.wgsl and splat.wgsl (concatenated at pipeline creation).

struct Frame {
    // World-to-camera, column-major.
    w2c: mat4x4<f32>,
    // fx, fy, cx, cy in pixels.
    intrinsics: vec4<f32>,
    // Camera centre (xyz), unused w.
    cam_pos: vec4<f32>,
    // Image width, height, SH degree to evaluate, coefficients per channel in the buffer.
    width: u32,
    height: u32,
    sh_degree: u32,
    sh_coeffs: u32,
    count: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
};

// A projected splat: centre and conic, opacity, colour, tile-aligned pixel box.
struct Splat2D {
    mean_conic_xy: vec4<f32>,   // mean.x, mean.y, conic.a, conic.b
    conic_z_opacity: vec4<f32>, // conic.c, opacity, depth, valid (1/0)
    color: vec4<f32>,           // r, g, b, unused
    bbox: vec4<f32>,            // x0, y0, x1, y1 in pixels
};

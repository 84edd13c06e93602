// Depth-sorted instanced quads composited front to back with the "under"
// blend (src * (1 - dst.a) + dst), so the target holds premultiplied colour
// and alpha = 1 - transmittance, exactly the CPU reference's sums.

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(2) var<storage, read> order: array<u32>;

struct VsOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) @interpolate(flat) mean_conic_xy: vec4<f32>,
    @location(1) @interpolate(flat) conic_z_opacity: vec4<f32>,
    @location(2) @interpolate(flat) color: vec4<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) vi: u32, @builtin(instance_index) ii: u32) -> VsOut {
    var out: VsOut;
    let s = splats[order[ii]];
    out.mean_conic_xy = s.mean_conic_xy;
    out.conic_z_opacity = s.conic_z_opacity;
    out.color = s.color;
    if (s.conic_z_opacity.w < 0.5) {
        out.pos = vec4<f32>(2.0, 2.0, 0.0, 1.0); // culled: a degenerate quad off screen
        return out;
    }
    // Two triangles: corners (0,0) (1,0) (0,1) (0,1) (1,0) (1,1).
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0));
    let px = mix(s.bbox.xy, s.bbox.zw, corners[vi]);
    let size = vec2<f32>(f32(frame.width), f32(frame.height));
    out.pos = vec4<f32>(px.x / size.x * 2.0 - 1.0, 1.0 - px.y / size.y * 2.0, 0.0, 1.0);
    return out;
}

@fragment
fn fs_main(in: VsOut) -> @location(0) vec4<f32> {
    // in.pos.xy is the pixel centre (x + 0.5, y + 0.5), as in gsplat.
    let d = in.mean_conic_xy.xy - in.pos.xy;
    let conic = vec3<f32>(in.mean_conic_xy.z, in.mean_conic_xy.w, in.conic_z_opacity.x);
    let sigma = 0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) + conic.y * d.x * d.y;
    let alpha = min(0.999, in.conic_z_opacity.y * exp(-sigma));
    if (sigma < 0.0 || alpha < 1.0 / 255.0) {
        discard;
    }
    return vec4<f32>(in.color.rgb * alpha, alpha);
}

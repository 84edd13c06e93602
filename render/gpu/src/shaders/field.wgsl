// Volume rendering of a triplane field, one invocation per pixel: the same
// sampling, field evaluation and compositing as the CPU reference
// (ttt-volume, ttt_scene::triplane), fixed midpoint samples: `samples` in
// the box, then, for a field with a shell, `shell_samples` beyond it in the
// contracted space (ttt_volume::shell_ts).
//
// A render is several dispatches, each marching samples [sample_begin,
// sample_end) and carrying (rgb, transmittance) in out_rgba to the next:
// llvmpipe (lavapipe) stops any loop after 65,535 iterations in total per
// invocation, which one pass over 64 samples of a 32 x 64 MLP exceeds.

struct FieldFrame {
    // Camera-to-world, column-major.
    c2w: mat4x4<f32>,
    // fx, fy, cx, cy in pixels.
    intrinsics: vec4<f32>,
    // Background rgb, box half-extent.
    background_extent: vec4<f32>,
    width: u32,
    height: u32,
    resolution: u32,
    channels: u32,
    hidden: u32,
    samples: u32,
    sample_begin: u32,
    sample_end: u32,
    // The shell's width (units of the box half-side; 0: none), its samples' reach.
    shell: vec4<f32>,
    shell_samples: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
};

@group(0) @binding(0) var<uniform> frame: FieldFrame;
// [3, R, R, C].
@group(0) @binding(1) var<storage, read> planes: array<f32>;
// b1 [H], W2 [4, H], b2 [4], W1 by channel [C, H].
@group(0) @binding(2) var<storage, read> mlp: array<f32>;
// Per pixel: premultiplied rgb and transmittance while passes remain; after the
// last, rgb and alpha (1 - transmittance).
@group(0) @binding(3) var<storage, read_write> out_rgba: array<vec4<f32>>;

const MAX_CHANNELS: u32 = 64u;
const MAX_HIDDEN: u32 = 128u;
const DENSITY_SHIFT: f32 = -4.0;

fn softplus(x: f32) -> f32 {
    if (x > 20.0) { return x; }
    return log(1.0 + exp(x));
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// Adds the bilinear lookup of plane `p` at cell coordinates (u, v) into `feature`.
fn add_plane(p: u32, u_in: f32, v_in: f32, feature: ptr<function, array<f32, 64>>) {
    let r = frame.resolution;
    let c = frame.channels;
    let top = f32(r - 1u);
    let u = clamp(u_in, 0.0, top);
    let v = clamp(v_in, 0.0, top);
    let u0 = u32(floor(u));
    let v0 = u32(floor(v));
    let u1 = min(u0 + 1u, r - 1u);
    let v1 = min(v0 + 1u, r - 1u);
    let fu = u - f32(u0);
    let fv = v - f32(v0);
    let base = p * r * r;
    let i00 = (base + v0 * r + u0) * c;
    let i10 = (base + v0 * r + u1) * c;
    let i01 = (base + v1 * r + u0) * c;
    let i11 = (base + v1 * r + u1) * c;
    let w00 = (1.0 - fu) * (1.0 - fv);
    let w10 = fu * (1.0 - fv);
    let w01 = (1.0 - fu) * fv;
    let w11 = fu * fv;
    for (var ch = 0u; ch < c; ch = ch + 1u) {
        (*feature)[ch] = (*feature)[ch] + w00 * planes[i00 + ch] + w10 * planes[i10 + ch] + w01 * planes[i01 + ch]
            + w11 * planes[i11 + ch];
    }
}

// Density (w) and colour (xyz) at a point of the box.
fn query(pt: vec3<f32>) -> vec4<f32> {
    let c = frame.channels;
    let h = frame.hidden;
    let e = frame.background_extent.w;
    let shell = frame.shell.x;
    var u = pt / e;
    if (shell > 0.0) {
        let m = max(max(abs(u.x), abs(u.y)), abs(u.z));
        if (m > 1.0) { u = u * ((1.0 + shell * (1.0 - 1.0 / m)) / m); }
        u = u / (1.0 + shell);
    }
    let q = (u + 1.0) * 0.5 * f32(frame.resolution) - 0.5;
    var feature: array<f32, 64>;
    for (var ch = 0u; ch < MAX_CHANNELS; ch = ch + 1u) { feature[ch] = 0.0; }
    add_plane(0u, q.x, q.y, &feature);
    add_plane(1u, q.x, q.z, &feature);
    add_plane(2u, q.y, q.z, &feature);
    let b1_at = 0u;
    let w2_at = h;
    let b2_at = 5u * h;
    let w1_at = 5u * h + 4u;
    var o = vec4<f32>(mlp[b2_at], mlp[b2_at + 1u], mlp[b2_at + 2u], mlp[b2_at + 3u]);
    for (var j = 0u; j < h; j = j + 1u) {
        var pre = mlp[b1_at + j];
        for (var ch = 0u; ch < c; ch = ch + 1u) {
            pre = pre + feature[ch] * mlp[w1_at + ch * h + j];
        }
        let act = max(pre, 0.0);
        o = o + act * vec4<f32>(mlp[w2_at + j], mlp[w2_at + h + j], mlp[w2_at + 2u * h + j], mlp[w2_at + 3u * h + j]);
    }
    return vec4<f32>(sigmoid(o.y), sigmoid(o.z), sigmoid(o.w), softplus(o.x + DENSITY_SHIFT));
}

// Distance at shell parameter u: start + e u / (1 - u).
fn shell_t(start: f32, e: f32, u: f32) -> f32 {
    return start + e * u / (1.0 - u);
}

@compute @workgroup_size(8, 8, 1)
fn render_field(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= frame.width || gid.y >= frame.height) { return; }
    let k = frame.intrinsics;
    let d_cam = vec3<f32>((f32(gid.x) + 0.5 - k.z) / k.x, (f32(gid.y) + 0.5 - k.w) / k.y, 1.0);
    let rot = mat3x3<f32>(frame.c2w[0].xyz, frame.c2w[1].xyz, frame.c2w[2].xyz);
    let d = normalize(rot * d_cam);
    let o = frame.c2w[3].xyz;
    let e = frame.background_extent.w;
    let inv = 1.0 / d;
    let t0 = (vec3<f32>(-e) - o) * inv;
    let t1 = (vec3<f32>(e) - o) * inv;
    let tmin = min(t0, t1);
    let tmax = max(t0, t1);
    let near = max(max(max(tmin.x, tmin.y), tmin.z), 0.0);
    let far = min(min(tmax.x, tmax.y), tmax.z);
    let pixel = gid.y * frame.width + gid.x;
    var rgb = vec3<f32>(0.0);
    var trans = 1.0;
    if (frame.sample_begin > 0u) {
        rgb = out_rgba[pixel].xyz;
        trans = out_rgba[pixel].w;
    }
    let n = max(frame.samples, 1u);
    let hits = far > near;
    var shell_n = 0u;
    if (frame.shell.x > 0.0) { shell_n = frame.shell_samples; }
    // The shell starts where the ray leaves the box, or at the camera if it misses it.
    var start = 0.0;
    if (hits) { start = far; }
    let du = frame.shell.y / f32(max(shell_n, 1u));
    for (var i = frame.sample_begin; i < min(frame.sample_end, n + shell_n); i = i + 1u) {
        var t = 0.0;
        var delta = 0.0;
        if (i < n) {
            if (!hits) { continue; }
            delta = (far - near) / f32(n);
            t = near + (f32(i) + 0.5) * delta;
        } else {
            let u0 = f32(i - n) * du;
            t = shell_t(start, e, u0 + 0.5 * du);
            delta = shell_t(start, e, u0 + du) - shell_t(start, e, u0);
        }
        let s = query(o + d * t);
        let alpha = 1.0 - exp(-s.w * delta);
        rgb = rgb + trans * alpha * s.xyz;
        trans = trans * (1.0 - alpha);
    }
    if (frame.sample_end >= n + shell_n) {
        out_rgba[pixel] = vec4<f32>(rgb, 1.0 - trans);
    } else {
        out_rgba[pixel] = vec4<f32>(rgb, trans);
    }
}

// Projection of 3D Gaussians to screen splats: the same maths as the CPU
// reference (render/src/cpu/project.rs), gsplat 1.5 classic.

struct Gaussian {
    mean_opacity: vec4<f32>,  // x, y, z, opacity logit
    log_scale: vec4<f32>,     // xyz, unused
    quat: vec4<f32>,          // w, x, y, z (raw)
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read> sh: array<f32>;
@group(0) @binding(3) var<storage, read_write> splats: array<Splat2D>;

const EPS_2D: f32 = 0.3;
const NEAR: f32 = 0.01;
const FAR: f32 = 1e12;
const TILE: f32 = 16.0;
const CLAMP_MARGIN: f32 = 0.3;

fn quat_to_mat(q_raw: vec4<f32>) -> mat3x3<f32> {
    let n = length(q_raw);
    var q = vec4<f32>(1.0, 0.0, 0.0, 0.0);
    if (n > 0.0) { q = q_raw / n; }
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    // Columns of the rotation matrix.
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn coeff(base: u32, i: u32) -> vec3<f32> {
    let o = base + 3u * i;
    return vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
}

fn eval_sh(base: u32, degree: u32, d: vec3<f32>) -> vec3<f32> {
    var c = 0.28209479177387814 * coeff(base, 0u);
    if (degree < 1u) { return c; }
    let x = d.x; let y = d.y; let z = d.z;
    c += 0.4886025119029199 * (-y * coeff(base, 1u) + z * coeff(base, 2u) - x * coeff(base, 3u));
    if (degree < 2u) { return c; }
    let xx = x * x; let yy = y * y; let zz = z * z;
    c += 1.0925484305920792 * x * y * coeff(base, 4u)
        - 1.0925484305920792 * y * z * coeff(base, 5u)
        + 0.31539156525252005 * (2.0 * zz - xx - yy) * coeff(base, 6u)
        - 1.0925484305920792 * x * z * coeff(base, 7u)
        + 0.5462742152960396 * (xx - yy) * coeff(base, 8u);
    if (degree < 3u) { return c; }
    c += -0.5900435899266435 * y * (3.0 * xx - yy) * coeff(base, 9u)
        + 2.890611442640554 * x * y * z * coeff(base, 10u)
        - 0.4570457994644658 * y * (4.0 * zz - xx - yy) * coeff(base, 11u)
        + 0.3731763325901154 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coeff(base, 12u)
        - 0.4570457994644658 * x * (4.0 * zz - xx - yy) * coeff(base, 13u)
        + 1.445305721320277 * z * (xx - yy) * coeff(base, 14u)
        - 0.5900435899266435 * x * (xx - 3.0 * yy) * coeff(base, 15u);
    return c;
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= frame.count) { return; }
    var out: Splat2D;
    out.conic_z_opacity = vec4<f32>(0.0);
    let g = gaussians[i];
    let mean = g.mean_opacity.xyz;
    let p = (frame.w2c * vec4<f32>(mean, 1.0)).xyz;
    if (!(p.z > NEAR && p.z < FAR)) { splats[i] = out; return; }

    let rot = mat3x3<f32>(frame.w2c[0].xyz, frame.w2c[1].xyz, frame.w2c[2].xyz);
    let m = quat_to_mat(g.quat) * mat3x3<f32>(
        vec3<f32>(exp(g.log_scale.x), 0.0, 0.0),
        vec3<f32>(0.0, exp(g.log_scale.y), 0.0),
        vec3<f32>(0.0, 0.0, exp(g.log_scale.z)));
    let cov_cam = rot * (m * transpose(m)) * transpose(rot);

    let fx = frame.intrinsics.x; let fy = frame.intrinsics.y;
    let cx = frame.intrinsics.z; let cy = frame.intrinsics.w;
    let w = f32(frame.width); let h = f32(frame.height);
    let tan_x = 0.5 * w / fx; let tan_y = 0.5 * h / fy;
    let tx = p.z * clamp(p.x / p.z, -(cx / fx + CLAMP_MARGIN * tan_x), (w - cx) / fx + CLAMP_MARGIN * tan_x);
    let ty = p.z * clamp(p.y / p.z, -(cy / fy + CLAMP_MARGIN * tan_y), (h - cy) / fy + CLAMP_MARGIN * tan_y);
    let j0 = vec3<f32>(fx / p.z, 0.0, -fx * tx / (p.z * p.z));
    let j1 = vec3<f32>(0.0, fy / p.z, -fy * ty / (p.z * p.z));
    let a = dot(j0, cov_cam * j0) + EPS_2D;
    let b = dot(j0, cov_cam * j1);
    let c = dot(j1, cov_cam * j1) + EPS_2D;
    let det = a * c - b * b;
    if (!(det > 0.0)) { splats[i] = out; return; }
    // gsplat 1.5.3's per-axis box of 3.33 sigma (as the CPU rasterizer's project.rs).
    let radius = ceil(3.33 * sqrt(vec2<f32>(a, c)));
    let m2 = vec2<f32>(fx * p.x / p.z + cx, fy * p.y / p.z + cy);
    if ((!(radius.x > 0.0) && !(radius.y > 0.0)) || m2.x + radius.x <= 0.0 || m2.x - radius.x >= w || m2.y + radius.y <= 0.0 || m2.y - radius.y >= h) {
        splats[i] = out; return;
    }
    // The union of the 16x16 tiles the splat touches, as the tile rasterizer sees it.
    let tiles = vec2<f32>(ceil(w / TILE), ceil(h / TILE));
    let r = radius / TILE;
    let t0 = min(max(floor(m2 / TILE - r), vec2<f32>(0.0)), tiles);
    let t1 = min(max(ceil(m2 / TILE + r), vec2<f32>(0.0)), tiles);

    let opacity = 1.0 / (1.0 + exp(-g.mean_opacity.w));
    // Outside the box of the ellipse where alpha >= 1/255 every pixel is skipped
    // anyway, so clipping the tile box to it draws the same image with far
    // fewer fragments.
    let level = log(255.0 * opacity);
    if (!(level > 0.0)) { splats[i] = out; return; }
    let ext = vec2<f32>(sqrt(2.0 * level * a), sqrt(2.0 * level * c));
    let box_min = max(t0 * TILE, floor(m2 - ext));
    let box_max = min(min(t1 * TILE, vec2<f32>(w, h)), ceil(m2 + ext));
    if (any(box_max <= box_min)) { splats[i] = out; return; }

    let dir = normalize(mean - frame.cam_pos.xyz);
    let color = max(eval_sh(i * frame.sh_coeffs * 3u, frame.sh_degree, dir) + 0.5, vec3<f32>(0.0));
    out.mean_conic_xy = vec4<f32>(m2, c / det, -b / det);
    out.conic_z_opacity = vec4<f32>(a / det, opacity, p.z, 1.0);
    out.color = vec4<f32>(color, 1.0);
    out.bbox = vec4<f32>(box_min, box_max);
    splats[i] = out;
}

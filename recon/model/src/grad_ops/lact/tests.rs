//! The LaCT ops against the composed tensor ops they replace.
use super::*;
use crate::grad_ops::max_abs;
use candle_core::{Device, Var};

fn var(shape: (usize, usize, usize), scale: f64, offset: f64) -> Var {
    let t = (Tensor::randn(0f32, 1.0, shape, &Device::Cpu).unwrap() * scale).unwrap();
    Var::from_tensor(&(t + offset).unwrap()).unwrap()
}

/// Two heads and more tokens than one block, so the blocks' partial sums are exercised.
const NH: usize = 2;
const N: usize = BLOCK_ROWS + 37;
const HD: usize = 8;
const DH: usize = 12;

fn weights() -> [Var; 3] {
    [var((NH, HD, DH), 0.5, 0.0), var((NH, DH, HD), 0.5, 0.0), var((NH, HD, DH), 0.5, 0.0)]
}

fn fast(w: &[Var; 3]) -> FastWeights {
    FastWeights { w0: w[0].as_tensor().clone(), w1: w[1].as_tensor().clone(), w2: w[2].as_tensor().clone() }
}

/// `sum_i <y_i, probe_i>`: a loss whose gradient reaches every output element.
fn probe_loss(ys: &[&Tensor], probes: &[Tensor]) -> Tensor {
    let terms: Vec<Tensor> = ys.iter().zip(probes).map(|(y, p)| (*y * p).unwrap().sum_all().unwrap()).collect();
    Tensor::stack(&terms, 0).unwrap().sum_all().unwrap()
}

fn assert_close(what: &str, a: &Tensor, b: &Tensor) {
    let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
    assert!(scale > 0.0 && diff <= 2e-5 * scale, "{what}: {diff} (scale {scale})");
}

#[test]
fn apply_matches_the_composed_network_in_values_and_gradients() {
    let w = weights();
    let x = var((NH, N, HD), 1.0, 0.0);
    let probe = Tensor::randn(0f32, 1.0, (NH, N, HD), &Device::Cpu).unwrap();
    let fused = apply(&fast(&w), x.as_tensor()).unwrap();
    let plain = crate::lact::apply_composed(&fast(&w), x.as_tensor()).unwrap();
    assert_close("f(x)", &fused, &plain);
    let gf = probe_loss(&[&fused], std::slice::from_ref(&probe)).backward().unwrap();
    let gp = probe_loss(&[&plain], std::slice::from_ref(&probe)).backward().unwrap();
    for (name, v) in [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("x", &x)] {
        assert_close(name, gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
    }
}

#[test]
fn update_gradients_match_the_composed_ones_in_values_and_second_derivatives() {
    let w = weights();
    let (k, v) = (var((NH, N, HD), 1.0, 0.0), var((NH, N, HD), 1.0, 0.0));
    let lr: Vec<Var> = (0..3).map(|_| var((NH, N, 1), 0.1, 0.3)).collect();
    let lrs = [lr[0].as_tensor(), lr[1].as_tensor(), lr[2].as_tensor()];
    let probes: Vec<Tensor> = [(NH, HD, DH), (NH, DH, HD), (NH, HD, DH)]
        .iter()
        .map(|&s| Tensor::randn(0f32, 1.0, s, &Device::Cpu).unwrap())
        .collect();
    let fused = dot_product_gradients(&fast(&w), k.as_tensor(), v.as_tensor(), lrs).unwrap();
    let plain = crate::lact::dot_product_gradients_composed(&fast(&w), k.as_tensor(), v.as_tensor(), lrs).unwrap();
    for (name, a, b) in [("G0", &fused.w0, &plain.w0), ("G1", &fused.w1, &plain.w1), ("G2", &fused.w2, &plain.w2)] {
        assert_close(name, a, b);
    }
    let gf = probe_loss(&[&fused.w0, &fused.w1, &fused.w2], &probes).backward().unwrap();
    let gp = probe_loss(&[&plain.w0, &plain.w1, &plain.w2], &probes).backward().unwrap();
    let named = [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("k", &k), ("v", &v)];
    for (name, t) in named.into_iter().chain([("lr0", &lr[0]), ("lr1", &lr[1]), ("lr2", &lr[2])]) {
        assert_close(name, gf.get(t.as_tensor()).unwrap(), gp.get(t.as_tensor()).unwrap());
    }
}

#[test]
fn packed_ops_read_their_token_range_and_columns() {
    let w = weights();
    let t = N + 20;
    let (start, len) = (11, N);
    // The packed projection: q | k | v per head, and the rates side by side.
    let qkv = var((NH, t, 3 * HD), 1.0, 0.0);
    let lr = var((NH, t, 3), 0.1, 0.3);
    let p = PackedTokens { qkv: qkv.as_tensor().clone(), lr: lr.as_tensor().clone() };
    let part = |i: usize| qkv.as_tensor().narrow(1, start, len).unwrap().narrow(2, i * HD, HD).unwrap();
    let rate = |j: usize| lr.as_tensor().narrow(1, start, len).unwrap().narrow(2, j, 1).unwrap();
    let (rates, probe) = ([rate(0), rate(1), rate(2)], Tensor::randn(0f32, 1.0, (NH, len, HD), &Device::Cpu).unwrap());
    let probes: Vec<Tensor> = [(NH, HD, DH), (NH, DH, HD), (NH, HD, DH)]
        .iter()
        .map(|&s| Tensor::randn(0f32, 1.0, s, &Device::Cpu).unwrap())
        .collect();
    let y = apply_packed(&fast(&w), &p, start, len).unwrap();
    let y_plain = crate::lact::apply_composed(&fast(&w), &part(0).contiguous().unwrap()).unwrap();
    assert_close("f(q)", &y, &y_plain);
    let g = dot_product_gradients_packed(&fast(&w), &p, start, len).unwrap();
    let (k, v) = (part(1).contiguous().unwrap(), part(2).contiguous().unwrap());
    let g_plain =
        crate::lact::dot_product_gradients_composed(&fast(&w), &k, &v, [&rates[0], &rates[1], &rates[2]]).unwrap();
    for (name, a, b) in [("G0", &g.w0, &g_plain.w0), ("G1", &g.w1, &g_plain.w1), ("G2", &g.w2, &g_plain.w2)] {
        assert_close(name, a, b);
    }
    let loss = |y: &Tensor, g: &FastWeights| {
        (probe_loss(&[y], std::slice::from_ref(&probe)) + probe_loss(&[&g.w0, &g.w1, &g.w2], &probes)).unwrap()
    };
    let gf = loss(&y, &g).backward().unwrap();
    let gp = loss(&y_plain, &g_plain).backward().unwrap();
    for (name, t) in [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("qkv", &qkv), ("lr", &lr)] {
        assert_close(name, gf.get(t.as_tensor()).unwrap(), gp.get(t.as_tensor()).unwrap());
    }
    // Nothing outside the range or the columns read.
    let dq = gf.get(qkv.as_tensor()).unwrap();
    assert_eq!(max_abs(&dq.narrow(1, 0, start).unwrap()), 0.0);
    assert_eq!(max_abs(&dq.narrow(1, start + len, t - start - len).unwrap()), 0.0);
}

#[test]
fn mismatched_shapes_are_errors() {
    let w = fast(&weights());
    let x = Tensor::zeros((NH, 5, HD + 1), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(apply(&w, &x).is_err());
    let k = Tensor::zeros((NH, 5, HD), candle_core::DType::F32, &Device::Cpu).unwrap();
    let lr = Tensor::zeros((NH, 4, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(dot_product_gradients(&w, &k, &k, [&lr, &lr, &lr]).is_err());
}

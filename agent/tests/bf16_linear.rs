//! The linear layers with bf16 products (`--precision bf16`), in a process of their own: the
//! precision is process-wide, and the library's tests compare the f32 layers bit for bit.

use std::sync::Mutex;

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use qtbench_agent::bf16_gemm::{available, round_to_bf16};
use qtbench_agent::linear::linear;
use qtbench_agent::precision::{matmul_precision, set_matmul_precision, MatmulPrecision};

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// One test at a time sets the process's precision.
static PRECISION: Mutex<()> = Mutex::new(());

/// y, dx, dW, db of `loss = Σ y·w` through the fused layer at `precision`.
fn pass(layer: &Linear, x: &Tensor<2>, w: &Tensor<2>, precision: MatmulPrecision) -> [Vec<f32>; 4] {
    let _only = PRECISION.lock().unwrap_or_else(|e| e.into_inner());
    set_matmul_precision(precision).unwrap();
    let x = x.clone().require_grad();
    let y = linear(layer, x.clone());
    let grads = (y.clone() * w.clone()).sum().backward();
    let out = [
        values(y),
        values(x.grad(&grads).unwrap()),
        values(layer.weight.val().grad(&grads).unwrap()),
        values(layer.bias.as_ref().unwrap().val().grad(&grads).unwrap()),
    ];
    set_matmul_precision(MatmulPrecision::F32).unwrap();
    out
}

/// Σ_k a[i, k]·b[k, j] of the bf16-rounded operands, in f64, for a [m, k] and b [k, n].
fn rounded_product(a: &[f32], b: &[f32], (m, n, k): (usize, usize, usize)) -> Vec<f64> {
    let mut out = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            out[i * n + j] = (0..k)
                .map(|p| round_to_bf16(a[i * k + p]) as f64 * round_to_bf16(b[p * n + j]) as f64)
                .sum();
        }
    }
    out
}

fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    (0..cols)
        .flat_map(|c| (0..rows).map(move |r| a[r * cols + c]))
        .collect()
}

fn assert_near(what: &str, got: &[f32], want: &[f64], tolerance: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tolerance * (1.0 + w.abs()),
            "{what}[{i}]: {g} against {w}"
        );
    }
}

#[test]
fn bf16_linear_layers_round_every_product_operand_and_nothing_else() {
    if !available() {
        let _only = PRECISION.lock().unwrap_or_else(|e| e.into_inner());
        let err = set_matmul_precision(MatmulPrecision::Bf16).unwrap_err();
        assert!(err.contains("AVX512-BF16"), "{err}");
        assert_eq!(matmul_precision(), MatmulPrecision::F32);
        return;
    }
    let device = Device::flex().autodiff();
    device.seed(21);
    // Past the product's threading threshold in the first shape's backward, under it in the
    // second's.
    for (rows, d_in, d_out) in [(600, 160, 200), (37, 9, 13)] {
        let mut layer = LinearConfig::new(d_in, d_out).init(&device);
        layer.bias = Some(Param::from_tensor(Tensor::random(
            [d_out],
            Distribution::Normal(0.0, 1.0),
            &device,
        )));
        let dist = Distribution::Normal(0.0, 1.0);
        let x = Tensor::<2>::random([rows, d_in], dist, &device);
        let w = Tensor::<2>::random([rows, d_out], dist, &device);
        let [y, dx, dw, db] = pass(&layer, &x, &w, MatmulPrecision::Bf16);
        let [y32, _, _, db32] = pass(&layer, &x, &w, MatmulPrecision::F32);
        let (xv, wv) = (
            values(x.clone().inner()),
            values(layer.weight.val().inner()),
        );
        let dy = values(w.clone().inner());
        let bias = values(layer.bias.as_ref().unwrap().val().inner());
        // y = round(x)·round(W) + b; dx = round(dy)·round(Wᵀ); dW = round(xᵀ)·round(dy).
        let mut want_y = rounded_product(&xv, &wv, (rows, d_out, d_in));
        for (i, v) in want_y.iter_mut().enumerate() {
            *v += bias[i % d_out] as f64;
        }
        assert_near("y", &y, &want_y, 1e-5);
        let want_dx = rounded_product(&dy, &transpose(&wv, d_in, d_out), (rows, d_in, d_out));
        assert_near("dx", &dx, &want_dx, 1e-5);
        let want_dw = rounded_product(&transpose(&xv, rows, d_in), &dy, (d_in, d_out, rows));
        assert_near("dW", &dw, &want_dw, 1e-4);
        // The bias gradient is no product: the same column sums as at f32.
        assert_eq!(db, db32);
        // And the products did change: bf16 is not f32 by another name.
        let largest = y
            .iter()
            .zip(&y32)
            .map(|(a, b)| (a - b).abs() / (1.0 + b.abs()))
            .fold(0.0f32, f32::max);
        assert!(largest > 1e-4, "largest difference from f32 {largest}");
    }
}

#[test]
fn bf16_linear_layers_are_bit_identical_on_any_thread_count() {
    if !available() {
        return;
    }
    let device = Device::flex().autodiff();
    device.seed(4);
    let layer = LinearConfig::new(200, 100).init(&device);
    let x = tensor(
        (0..400 * 200).map(|i| ((i as f32) * 0.37).sin()).collect(),
        [400, 200],
        &device,
    );
    let w = tensor(
        (0..400 * 100).map(|i| ((i as f32) * 0.11).cos()).collect(),
        [400, 100],
        &device,
    );
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| pass(&layer, &x, &w, MatmulPrecision::Bf16))
            .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
    };
    assert_eq!(run(1), run(3));
}

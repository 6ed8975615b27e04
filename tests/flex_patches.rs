//! The patches deer carries in its copy of burn's CPU backend (`vendor/burn-flex`, described in
//! its PATCHES.md) keep burn-flex's behaviour: new buffers are zeros (f32 and the 8-byte int, two
//! of the first patch's branches); matmul outputs, which gemm now writes into uninitialised
//! memory, are the product (against a float64 sum) for the shapes the learner uses, odd ones and
//! transposed operands, even where the allocator hands back memory full of NaN; and a product
//! computed on a rayon worker (no gemm threads there) is bit for bit the one computed off it.

use burn::prelude::*;
use burn::tensor::{DType, f16};
use deer::rng::Rng;

fn normals(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed, 3);
    (0..n).map(|_| rng.normal() as f32).collect()
}

#[test]
fn new_buffers_are_zeros_four_and_eight_bytes_wide() {
    let device = Device::flex();
    for n in [1, 3, 64, 65_537] {
        let f = Tensor::<1>::zeros([n], &device).into_data();
        assert!(f.as_bytes().iter().all(|&b| b == 0), "f32 zeros([{n}])");
        let i = Tensor::<1, Int>::zeros([n], &device).into_data();
        assert!(i.as_bytes().iter().all(|&b| b == 0), "int zeros([{n}])");
    }
}

/// `got` (`[m, n]`) against the float64 product of `a` (`[m, k]`) and `b` (`[k, n]`).
fn assert_product(got: &[f32], a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize)) {
    assert_eq!(got.len(), m * n);
    for i in 0..m {
        for j in 0..n {
            let terms = (0..k).map(|p| a[i * k + p] as f64 * b[p * n + j] as f64);
            let (want, size): (f64, f64) = terms.fold((0.0, 0.0), |(s, z), t| (s + t, z + t.abs()));
            let g = got[i * n + j] as f64;
            // f32 summation error is bounded by k * eps * sum |terms|; allow well under that
            assert!(
                (g - want).abs() <= 1e-5 * size,
                "[{m},{k},{n}] ({i}, {j}): {g} vs {want}"
            );
        }
    }
}

fn product(a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), device: &Device) -> Vec<f32> {
    let x = Tensor::<2>::from_data(TensorData::new(a.to_vec(), [m, k]), device);
    let w = Tensor::<2>::from_data(TensorData::new(b.to_vec(), [k, n]), device);
    x.matmul(w).into_data().try_to_vec::<f32>().unwrap()
}

const SHAPES: [(usize, usize, usize); 6] = [
    (256, 17, 256),
    (128, 256, 256),
    (256, 256, 1),
    (5, 3, 7),
    (1, 256, 6),
    (256, 256, 256),
];

#[test]
fn matmul_outputs_are_the_product() {
    let device = Device::flex();
    for dims @ (m, k, n) in SHAPES {
        let (a, b) = (normals(m * k, 1), normals(k * n, 2));
        assert_product(&product(&a, &b, dims, &device), &a, &b, dims);
    }
}

#[test]
fn matmul_outputs_never_show_old_memory() {
    let device = Device::flex();
    for dims @ (m, k, n) in SHAPES {
        let (a, b) = (normals(m * k, 3), normals(k * n, 4));
        for _ in 0..4 {
            // memory of the output's size, full of NaN, back to the allocator
            drop(Tensor::<2>::full([m, n], f32::NAN, &device).into_data());
            assert_product(&product(&a, &b, dims, &device), &a, &b, dims);
        }
        // both operands transposed views, as in a backward pass: (b^T a^T) = (a b)^T
        let at = Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &device).transpose();
        let bt = Tensor::<2>::from_data(TensorData::new(b.clone(), [k, n]), &device).transpose();
        drop(Tensor::<2>::full([n, m], f32::NAN, &device).into_data());
        let got = bt.matmul(at).transpose().into_data().try_to_vec::<f32>().unwrap();
        assert_product(&got, &a, &b, dims);
    }
    // an empty inner dimension is a sum of nothing
    let z = product(&[], &[], (3, 0, 4), &device);
    assert_eq!(z, vec![0.0; 12]);
}

#[test]
fn matmul_on_a_rayon_worker_is_bit_for_bit_the_same() {
    let device = Device::flex();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    for dims @ (m, k, n) in [(256, 256, 256), (512, 256, 256), (128, 256, 256)] {
        let (a, b) = (normals(m * k, 5), normals(k * n, 6));
        // off the pool gemm may split a product this large over threads; on a worker it does not
        let off = product(&a, &b, dims, &device);
        let on = pool.install(|| product(&a, &b, dims, &device));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&off), bits(&on), "[{m},{k},{n}]");
    }
}

#[test]
fn shared_and_narrowed_tensors_read_out_their_values() {
    let device = Device::flex();
    let v = normals(6 * 5, 7);
    let x = Tensor::<2>::from_data(TensorData::new(v.clone(), [6, 5]), &device);
    // shared: the clone still holds the buffer, so reading copies it
    let shared = x.clone().into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(shared, v);
    // narrowed: contiguous at offset 0 in a longer buffer
    let top = x.clone().slice(0..2).into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(top, v[..10]);
    drop(x);
    let ints: Vec<i64> = (0..12).map(|i| i * 1_000_007 - 5).collect();
    let xi = Tensor::<1, Int>::from_data(TensorData::new(ints.clone(), [12]), &device).cast(DType::I64);
    let keep = xi.clone();
    let got = xi.into_data();
    assert_eq!(got.dtype(), DType::I64);
    assert_eq!(got.try_to_vec::<i64>().unwrap(), ints);
    assert_eq!(
        keep.slice(0..3).into_data().try_to_vec::<i64>().unwrap(),
        ints[..3]
    );
    let xh = Tensor::<1>::from_data(TensorData::new(v.clone(), [30]), &device).cast(DType::F16);
    let want = xh
        .clone()
        .cast(DType::F32)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let keep = xh.clone();
    let got = xh.into_data();
    assert_eq!(got.dtype(), DType::F16);
    let got: Vec<f32> = got
        .as_slice::<f16>()
        .unwrap()
        .iter()
        .map(|h| h.to_f32())
        .collect();
    assert_eq!(got, want);
    drop(keep);
}

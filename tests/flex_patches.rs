//! The patch deer carries in its copy of burn's CPU backend (`vendor/burn-flex`, described in its
//! PATCHES.md: new buffers are typed zeroed vectors, not re-copied byte vectors) keeps burn-flex's
//! behaviour: new buffers are zeros (f32 and the 8-byte int, two of the patch's branches), and
//! matmul outputs written into them are the product (against a float64 sum), for the shapes the
//! learner uses and odd ones.

use burn::prelude::*;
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

#[test]
fn matmul_outputs_are_the_product() {
    let device = Device::flex();
    for (m, k, n) in [
        (256, 17, 256),
        (128, 256, 256),
        (256, 256, 1),
        (5, 3, 7),
        (1, 256, 6),
    ] {
        let (a, b) = (normals(m * k, 1), normals(k * n, 2));
        let x = Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &device);
        let w = Tensor::<2>::from_data(TensorData::new(b.clone(), [k, n]), &device);
        let got = x.matmul(w).into_data().try_to_vec::<f32>().unwrap();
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
}

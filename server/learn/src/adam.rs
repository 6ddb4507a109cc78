//! Adam(W) as candle-nn's [`AdamW`](candle_nn::optim::AdamW) computes it, fused into one pass.
//!
//! candle-nn's optimiser applies about a dozen separate tensor operations to every parameter,
//! each a pass over the tensor on one thread with a fresh allocation; for the retrieval MLP's
//! 6.5 M weights that was 170 ms a step, twice the forward and backward passes together. This is
//! the same update in the same order of floating-point operations (Kingma & Ba with bias
//! correction, decoupled weight decay as AdamW), done element by element in one loop over each
//! parameter. The gradients are candle's (autograd); only the update is here. The test checks it
//! against candle-nn's `AdamW` step by step.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::optim::{Optimizer, ParamsAdamW};

/// One parameter and its moment estimates.
#[derive(Debug)]
struct Moments {
    var: Var,
    first: Vec<f32>,
    second: Vec<f32>,
}

/// Adam with decoupled weight decay (`weight_decay = 0` is plain Adam).
#[derive(Debug)]
pub struct FusedAdamW {
    params: ParamsAdamW,
    vars: Vec<Moments>,
    step_t: i32,
}

impl Optimizer for FusedAdamW {
    type Config = ParamsAdamW;

    fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<Self> {
        let vars = vars
            .into_iter()
            .filter(|var| var.dtype() == candle_core::DType::F32)
            .map(|var| {
                let n = var.elem_count();
                Moments {
                    var,
                    first: vec![0.0; n],
                    second: vec![0.0; n],
                }
            })
            .collect();
        Ok(Self {
            params,
            vars,
            step_t: 0,
        })
    }

    fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let p = &self.params;
        // The constants as candle-nn forms them (in f64), applied in f32 as its affine ops do.
        let lr = p.lr as f32;
        let decay = (1.0 - p.lr * p.weight_decay) as f32;
        let (beta1, beta2) = (p.beta1 as f32, p.beta2 as f32);
        let (one_minus_beta1, one_minus_beta2) = ((1.0 - p.beta1) as f32, (1.0 - p.beta2) as f32);
        let scale_m = (1.0 / (1.0 - p.beta1.powi(self.step_t))) as f32;
        let scale_v = (1.0 / (1.0 - p.beta2.powi(self.step_t))) as f32;
        let eps = p.eps as f32;
        for slot in &mut self.vars {
            let Some(grad) = grads.get(&slot.var) else {
                continue;
            };
            let grad = grad.flatten_all()?.to_vec1::<f32>()?;
            let mut theta = slot.var.flatten_all()?.to_vec1::<f32>()?;
            for (((t, g), m), v) in theta
                .iter_mut()
                .zip(&grad)
                .zip(&mut slot.first)
                .zip(&mut slot.second)
            {
                *m = *m * beta1 + *g * one_minus_beta1;
                *v = *v * beta2 + (*g * *g) * one_minus_beta2;
                let m_hat = *m * scale_m;
                let v_hat = *v * scale_v;
                *t = *t * decay - (m_hat / (v_hat.sqrt() + eps)) * lr;
            }
            let next = Tensor::from_vec(theta, slot.var.shape(), slot.var.device())?;
            slot.var.set(&next)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use candle_core::Device;
    use candle_nn::optim::AdamW;

    use super::*;

    /// A small regression, trained side by side by both optimisers from the same start.
    #[test]
    fn same_steps_as_candle_nn_adamw() {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(
            (0..24).map(|i| (i as f32 * 0.37).sin()).collect(),
            (6, 4),
            &dev,
        )
        .unwrap();
        let y = Tensor::from_vec(vec![1.0f32, -1.0, 0.5, 2.0, 0.0, -0.5], (6, 1), &dev).unwrap();
        let w0: Vec<f32> = vec![0.1, -0.2, 0.3, 0.05];
        for weight_decay in [0.0, 0.1] {
            let params = ParamsAdamW {
                lr: 0.05,
                weight_decay,
                ..ParamsAdamW::default()
            };
            let fresh =
                || Var::from_tensor(&Tensor::from_vec(w0.clone(), (4, 1), &dev).unwrap()).unwrap();
            let (wa, wb) = (fresh(), fresh());
            let mut a = FusedAdamW::new(vec![wa.clone()], params.clone()).unwrap();
            let mut b = AdamW::new(vec![wb.clone()], params).unwrap();
            let loss = |w: &Var| {
                (x.matmul(w.as_tensor()).unwrap() - &y)
                    .unwrap()
                    .sqr()
                    .unwrap()
                    .mean_all()
                    .unwrap()
            };
            let first = loss(&wa).to_scalar::<f32>().unwrap();
            for _ in 0..25 {
                a.backward_step(&loss(&wa)).unwrap();
                b.backward_step(&loss(&wb)).unwrap();
            }
            let (ga, gb) = (
                wa.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                wb.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            );
            for (p, q) in ga.iter().zip(&gb) {
                assert!((p - q).abs() < 1e-6, "{ga:?} vs {gb:?}");
            }
            assert_ne!(ga, w0, "the weights moved");
            let last = loss(&wa).to_scalar::<f32>().unwrap();
            assert!(last < 0.5 * first, "loss {first} -> {last}");
        }
    }
}

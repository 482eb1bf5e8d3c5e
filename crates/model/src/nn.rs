//! Small building blocks shared by the networks (SPEC §0, §4.1): GroupNorm over a stacked (N, C)
//! batch, unary blocks, tensor helpers.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

/// LeakyReLU slope of the backbone.
pub const LEAKY_SLOPE: f64 = 0.1;

/// GroupNorm on an (N, C) matrix treated as one instance (1, C, N): the statistics of each group
/// run over all N points of the stacked pair (ref and src together, SPEC §4.1 quirk). Not named
/// `GroupNorm` so burn's PyTorch adapter leaves `weight`/`bias` as they are.
#[derive(Module, Debug)]
pub struct PointGroupNorm {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
    groups: usize,
}

impl PointGroupNorm {
    pub fn new(groups: usize, channels: usize, device: &Device) -> Self {
        PointGroupNorm {
            weight: Param::from_tensor(Tensor::ones([channels], device)),
            bias: Param::from_tensor(Tensor::zeros([channels], device)),
            groups,
        }
    }

    /// (N, C) → (N, C)
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let [n, c] = x.dims();
        let g = self.groups;
        // statistics in f64 on the CPU: an f32 running sum over ~10⁵ points drifts by ~1e-5
        // relative. GPUs keep f32: many lack f64, and wgpu's f64 backward of this block is wrong
        // in burn 0.22.1 (gradients off by ~10% on lavapipe, tests/wgpu.rs), while f32 agrees.
        let wide = x.device() == Device::flex();
        let xg = x.reshape([n, g, c / g]);
        let xg = if wide { xg.cast(burn::tensor::FloatDType::F64) } else { xg };
        let mean = xg.clone().mean_dim(2).mean_dim(0); // (1, G, 1)
        let centered = xg - mean;
        let var = centered.clone().square().mean_dim(2).mean_dim(0);
        let y = centered / (var + 1e-5).sqrt();
        let y = if wide { y.cast(burn::tensor::FloatDType::F32) } else { y };
        let y = y.reshape([n, c]);
        y * self.weight.val().unsqueeze_dim(0) + self.bias.val().unsqueeze_dim(0)
    }
}

/// `GroupNorm` wrapper of the reference (`norm.norm.*` in checkpoints).
#[derive(Module, Debug)]
pub struct NormWrapper {
    pub norm: PointGroupNorm,
}

/// Linear → GroupNorm → (LeakyReLU).
#[derive(Module, Debug)]
pub struct UnaryBlock {
    pub mlp: Linear,
    pub norm: NormWrapper,
    relu: bool,
}

impl UnaryBlock {
    pub fn new(d_in: usize, d_out: usize, groups: usize, relu: bool, device: &Device) -> Self {
        UnaryBlock {
            mlp: LinearConfig::new(d_in, d_out).init(device),
            norm: NormWrapper { norm: PointGroupNorm::new(groups, d_out, device) },
            relu,
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = self.norm.norm.forward(self.mlp.forward(x));
        if self.relu {
            leaky_relu(y, LEAKY_SLOPE)
        } else {
            y
        }
    }
}

/// Linear only (`LastUnaryBlock`).
#[derive(Module, Debug)]
pub struct LastUnaryBlock {
    pub mlp: Linear,
}

impl LastUnaryBlock {
    pub fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        LastUnaryBlock { mlp: LinearConfig::new(d_in, d_out).init(device) }
    }
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(x)
    }
}

/// (N, 3) f32 points as a tensor.
pub fn points_tensor(points: &[[f32; 3]], device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [points.len(), 3]), device)
}

pub fn float_tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

pub fn int_tensor<const D: usize>(data: Vec<i64>, shape: [usize; D], device: &Device) -> Tensor<D, Int> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Rows of `x` (N, C) gathered by `index` (M·H flattened) after appending a zero shadow row.
pub fn gather_padded(x: Tensor<2>, index: Tensor<1, Int>) -> Tensor<2> {
    let [_, c] = x.dims();
    let device = x.device();
    Tensor::cat(vec![x, Tensor::zeros([1, c], &device)], 0).select(0, index)
}

/// Reads a tensor back as f32 values.
pub fn to_vec<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 tensor")
}

/// Sets every parameter value below f32's smallest normal (1.2e-38) in magnitude to zero.
/// Weights whose gradient stays under the weight-decay pull decay geometrically through Adam into
/// the subnormal range, where each multiply takes a microcode assist on x86: a trained HOTR ran
/// 7× slower than a fresh one (0.87 s against 0.12 s). Such values contribute nothing at f32
/// precision, so zero is the same function.
pub struct FlushSubnormals;

impl burn::module::ModuleMapper for FlushSubnormals {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| {
            let grad = t.is_require_grad();
            let tiny = t.clone().abs().lower_elem(f32::MIN_POSITIVE);
            // detached after the fill: a parameter must be a leaf of the autodiff graph
            let t = t.mask_fill(tiny, 0.0).detach();
            if grad {
                t.require_grad()
            } else {
                t
            }
        })
    }
}

/// Every float parameter of `m` by its module path (e.g. `hotr.l_self.weight`), with its values.
fn named_floats<M: burn::module::Module>(m: &M) -> Vec<(String, burn::tensor::TensorData)> {
    struct Collect {
        path: Vec<String>,
        out: Vec<(String, burn::tensor::TensorData)>,
    }
    impl burn::module::ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.push((self.path.join("."), param.val().into_data()));
        }
    }
    let mut c = Collect { path: Vec::new(), out: Vec::new() };
    m.visit(&mut c);
    c.out
}

/// Non-empty and every value exactly zero.
fn all_zero(d: &burn::tensor::TensorData) -> bool {
    let mut v = d.iter::<f32>().peekable();
    v.peek().is_some() && v.all(|x| x == 0.0)
}

/// Names of the float parameters (module paths, e.g. `hotr.l_self.weight`) whose values are all
/// exactly zero: after [`FlushSubnormals`], parameters that weight decay has driven out of the
/// network (a zero weight with a zero partner gets no gradient back).
pub fn zero_parameters<M: burn::module::Module>(m: &M) -> Vec<String> {
    named_floats(m).into_iter().filter(|(_, d)| all_zero(d)).map(|(n, _)| n).collect()
}

/// `m` with every float parameter that is all exactly zero (see [`zero_parameters`]) replaced by
/// the same-path parameter of `fresh`, a newly initialised module of the same configuration, where
/// that one is not zero too; the names of those replaced. The restart of tensors that weight decay
/// drove out of the network.
pub fn reinit_zero_parameters<M: burn::module::Module>(m: M, fresh: &M) -> (M, Vec<String>) {
    struct Replace {
        path: Vec<String>,
        values: std::collections::HashMap<String, burn::tensor::TensorData>,
        names: Vec<String>,
    }
    impl burn::module::ModuleMapper for Replace {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let name = self.path.join(".");
            // zero by initialisation too (LayerNorm's β, zero-initialised biases): left as they are
            let dead = all_zero(&param.val().into_data());
            let Some(data) = self.values.remove(&name).filter(|d| dead && !all_zero(d)) else {
                return param;
            };
            self.names.push(name);
            param.map(|t| {
                let grad = t.is_require_grad();
                let t = Tensor::<D>::from_data(data, &t.device());
                if grad {
                    t.require_grad()
                } else {
                    t
                }
            })
        }
    }
    let values = named_floats(fresh).into_iter().collect();
    let mut r = Replace { path: Vec::new(), values, names: Vec::new() };
    let m = m.map(&mut r);
    (m, r.names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;

    #[test]
    fn subnormal_parameters_become_zero_and_stay_trainable() {
        let device = Device::flex().autodiff();
        let mut lin = LinearConfig::new(2, 2).init(&device);
        let w = [1e-40f32, 0.5, -1e-39, -f32::MIN_POSITIVE];
        lin.weight = Param::from_tensor(float_tensor(w.to_vec(), [2, 2], &device));
        let mut lin = lin.map(&mut FlushSubnormals);
        assert_eq!(to_vec(lin.weight.val()), vec![0.0, 0.5, 0.0, -f32::MIN_POSITIVE]);
        assert!(zero_parameters(&lin).is_empty());
        let bias = lin.bias.take().unwrap();
        lin.bias = Some(Param::from_tensor(bias.val().zeros_like()));
        assert_eq!(zero_parameters(&lin), vec!["bias".to_string()]);
        // still a leaf that takes gradients
        let x = float_tensor(vec![1.0, 2.0], [1, 2], &device);
        let grads = lin.forward(x).sum().backward();
        let g = lin.weight.grad(&grads).map(to_vec).expect("a gradient for the flushed weight");
        assert_eq!(g, vec![1.0, 1.0, 2.0, 2.0]);
    }
}

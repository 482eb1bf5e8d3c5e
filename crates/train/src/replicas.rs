//! Data-parallel training (issue 14; SPEC §8 with an effective batch of N pairs): N model
//! replicas, one pair each per optimizer step, their gradients averaged before one Adam step.
//!
//! Two reductions, chosen by what the devices support in burn 0.22.1:
//! - [`Reduction::Collective`]: burn's own all-reduce, the machinery behind burn-train's DDP
//!   strategy. The replicas' parameters are marked distributed, and burn averages each gradient
//!   across the devices during backward (NCCL on CUDA). burn 0.22.1 implements it for CUDA
//!   only: flex has no collective and wgpu's returns "no device transport".
//! - [`Reduction::Mean`]: on flex (one thread per replica on the CPU) and wgpu, the mean of the
//!   replicas' gradients on the first device, parameter by parameter. CPU replicas each run in
//!   their own rayon pool as wide as the machine: on the shared pool their parallel kernels
//!   queue behind each other's.
//!
//! A step of more pairs than replicas gives each replica several, longest first
//! ([`assign_longest_first`]).
//!
//! Either way every replica is forked from the one model at the start of a step, so all of them
//! hold the same parameters, and the step equals one device accumulating the same N pairs.

use burn::module::{Module, ModuleMapper, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::distributed::{DistributedConfig, DistributedContext, ReduceOperation};
use sgnet_geom::Pyramid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;

use crate::losses::CircleLossConfig;
use crate::trainer::{average_gradients, pair_gradients, Sample};

/// How the replicas' gradients are averaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduction {
    /// burn's all-reduce (mean) during backward, across distinct devices.
    Collective,
    /// The mean of the gradients on the first device.
    Mean,
}

/// One step's results of a replica: coarse loss, fine loss, PIR.
pub type PairLosses = (f64, f64, f64);

/// The replicas' devices (autodiff form) and their reduction. The communication server of a
/// collective lives as long as this value.
pub struct Replicas {
    devices: Vec<Device>,
    reduction: Reduction,
    /// CPU replicas: a rayon pool each (None on GPUs and for one replica).
    pools: Option<Vec<rayon::ThreadPool>>,
    _context: Option<DistributedContext>,
}

impl std::fmt::Debug for Replicas {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Replicas").field("devices", &self.devices).field("reduction", &self.reduction).finish()
    }
}

/// Marks a replica's parameters for burn's gradient synchronisation (by their `ParamId`, which
/// a fork keeps, so the same parameter meets itself on every device).
struct Distribute;

impl ModuleMapper for Distribute {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        Param::from_mapped_value(id, tensor.set_distributed(id), mapper)
    }
}

impl Replicas {
    /// `devices[i]` runs replica i (the same device may repeat: threads on it). `collective`
    /// asks for burn's all-reduce; it needs distinct devices of a backend that has one.
    pub fn new(devices: Vec<Device>, collective: bool) -> Self {
        let devices: Vec<Device> = devices.into_iter().map(|d| d.autodiff()).collect();
        assert!(!devices.is_empty(), "at least one replica");
        let distinct = devices.iter().enumerate().all(|(i, d)| !devices[..i].contains(d));
        if collective && devices.len() > 1 && distinct {
            let config = DistributedConfig { all_reduce_op: ReduceOperation::Mean };
            let context = DistributedContext::init(devices.clone(), config);
            Replicas { devices, reduction: Reduction::Collective, pools: None, _context: Some(context) }
        } else {
            Replicas { devices, reduction: Reduction::Mean, pools: None, _context: None }
        }
    }

    /// `n` replicas as threads on one CPU device, each with its own rayon pool as wide as the
    /// machine: the replicas' kernels do not queue behind each other, and when one replica's pair
    /// is done early the other's parallel kernels take the freed cores (pairs differ up to 10×).
    pub fn threads(device: &Device, n: usize) -> Self {
        let n = n.max(1);
        let mut r = Replicas::new(vec![device.clone(); n], false);
        if n > 1 {
            let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
            let pools: Result<Vec<_>, _> =
                (0..n).map(|_| rayon::ThreadPoolBuilder::new().num_threads(cores).build()).collect();
            // without pools the replicas share rayon's global one: slower, not wrong
            r.pools = pools.ok();
        }
        r
    }

    pub fn len(&self) -> usize {
        self.devices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.devices.is_empty()
    }

    pub fn reduction(&self) -> Reduction {
        self.reduction
    }

    /// The first device: the model, its optimizer and the averaged gradients live there.
    pub fn main(&self) -> &Device {
        &self.devices[0]
    }

    pub fn devices(&self) -> &[Device] {
        &self.devices
    }

    /// Forward, losses and backward of every pair of one optimizer step: the averaged gradients
    /// (each pair weighs the same) on the main device and each pair's losses, in order. Up to
    /// [`Replicas::len`] pairs run one per replica; with more, the pairs go to the replicas longest
    /// first, each to the least loaded ([`assign_longest_first`]), and each replica runs its own in
    /// turn, so that a step does not wait for one replica's two large pairs.
    pub fn gradients(
        &self,
        model: &GeoTransformer,
        mcfg: &ModelConfig,
        pairs: &[(&Sample, &Pyramid, u64)],
        circle: &CircleLossConfig,
    ) -> (GradientsParams, Vec<PairLosses>) {
        assert!(!pairs.is_empty(), "a step needs a pair");
        // a collective waits for every device once per backward: one pair per replica only
        let collective = self.reduction == Reduction::Collective && pairs.len() == self.len();
        let work: Vec<Vec<usize>> = if pairs.len() <= self.len() {
            (0..pairs.len()).map(|i| vec![i]).collect()
        } else {
            let sizes: Vec<usize> = pairs.iter().map(|(_, pyr, _)| pyr.points[0].len()).collect();
            assign_longest_first(&sizes, self.len())
        };
        let replica = |i: usize| {
            let m = if i == 0 { model.clone() } else { model.clone().fork(&self.devices[i]) };
            (if collective { m.map(&mut Distribute) } else { m }, self.devices[i].clone())
        };
        let run = |r: usize, m: GeoTransformer, dev: Device| -> Vec<(usize, (GradientsParams, f64, f64, f64))> {
            let job = || {
                work[r]
                    .iter()
                    .map(|&i| {
                        let (sample, pyr, seed) = pairs[i];
                        (i, pair_gradients(&m, mcfg, sample, pyr, seed, circle, &dev))
                    })
                    .collect()
            };
            match self.pools.as_ref().filter(|_| work.len() > 1) {
                Some(pools) => pools[r].install(job),
                None => job(),
            }
        };
        let mut results: Vec<(usize, (GradientsParams, f64, f64, f64))> = std::thread::scope(|s| {
            let handles: Vec<_> = (1..work.len())
                .map(|r| {
                    let (m, dev) = replica(r);
                    s.spawn(move || run(r, m, dev))
                })
                .collect();
            let (m, dev) = replica(0);
            let mut out = run(0, m, dev);
            for h in handles {
                out.extend(h.join().expect("a replica thread panicked"));
            }
            out
        });
        results.sort_by_key(|r| r.0);
        let losses = results.iter().map(|(_, r)| (r.1, r.2, r.3)).collect();
        let mut grads: Vec<GradientsParams> = results.into_iter().map(|(_, r)| r.0).collect();
        let grads = if collective {
            // every replica holds the same mean after the all-reduce: keep the main device's
            grads.swap_remove(0)
        } else {
            let main = self.main().clone().inner();
            let grads = grads.into_iter().map(|g| g.to_device(&main, model)).collect();
            average_gradients(model, grads)
        };
        (grads, losses)
    }
}

/// Longest processing time first (Graham's LPT rule): items by decreasing size, each to the bin
/// with the least total so far (ties: the lower bin, and equal sizes keep their order). Returns
/// each bin's items in the order they were given to it; bins may be empty.
pub fn assign_longest_first(sizes: &[usize], bins: usize) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]).then(a.cmp(&b)));
    let mut out = vec![Vec::new(); bins.max(1)];
    let mut load = vec![0usize; bins.max(1)];
    for i in order {
        let b = (0..load.len()).min_by_key(|&b| (load[b], b)).expect("a bin");
        load[b] += sizes[i];
        out[b].push(i);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::assign_longest_first;

    #[test]
    fn longest_first_balances_the_bins() {
        // in their order, pairs of replicas would wait for 9, then 8, then 2: 19; longest first
        // gives 9 + 2 + 2 against 8 + 3 + 1
        let bins = assign_longest_first(&[2, 9, 3, 8, 1, 2], 2);
        assert_eq!(bins, vec![vec![1, 0, 5], vec![3, 2, 4]]);
        let load = |b: &[usize]| b.iter().map(|&i| [2, 9, 3, 8, 1, 2][i]).sum::<usize>();
        assert_eq!((load(&bins[0]), load(&bins[1])), (13, 12));
        assert_eq!(assign_longest_first(&[5], 3), vec![vec![0], vec![], vec![]]);
    }
}

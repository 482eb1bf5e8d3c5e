//! Backend selection at run time (`--backend`): burn 0.22 tensors dispatch by `Device`.

use burn::prelude::Device;

/// The backends compiled into this binary.
pub fn available() -> Vec<&'static str> {
    let mut v = vec!["flex"];
    if cfg!(feature = "wgpu") {
        v.push("wgpu");
    }
    if cfg!(feature = "cuda") {
        v.push("cuda");
    }
    if cfg!(feature = "tch") {
        v.push("tch");
    }
    v
}

/// `flex` (pure-Rust CPU, default), `wgpu`, `cuda` or `tch` when compiled in.
pub fn device(name: &str) -> crate::Result<Device> {
    match name {
        "flex" | "cpu" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(Default::default())),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "tch")]
        "tch" => Ok(Device::libtorch()),
        other => Err(crate::Error::NotAvailable(format!(
            "backend {other:?} is not in this build (available: {}); rebuild with `--features {other}`",
            available().join(", ")
        ))),
    }
}

/// `n` training replicas on backend `name` (`--replicas N --backend B`): threads on the CPU for
/// flex, GPUs 0..n−1 for wgpu and cuda. CUDA's replicas average their gradients with burn's
/// collective all-reduce (NCCL); burn 0.22.1 has none for flex and wgpu, where the replicas'
/// gradients are averaged on the first device (see `sgnet_train::replicas`).
pub fn replicas(name: &str, n: usize) -> crate::Result<sgnet_train::replicas::Replicas> {
    use sgnet_train::replicas::Replicas;
    let n = n.max(1);
    let base = device(name)?;
    let Some(gpus) = gpu_list(name) else { return Ok(Replicas::threads(&base, n)) };
    if n == 1 {
        return Ok(Replicas::new(vec![base], false));
    }
    if gpus.len() < n {
        return Err(crate::Error::NotAvailable(format!(
            "--replicas {n} on {name}: this machine has {} {name} device(s); use --replicas {} or fewer",
            gpus.len(),
            gpus.len().max(1)
        )));
    }
    Ok(Replicas::new(gpus.into_iter().take(n).collect(), name == "cuda"))
}

/// The GPUs of a GPU backend in this build; None for the CPU backends.
fn gpu_list(name: &str) -> Option<Vec<Device>> {
    #[cfg(any(feature = "wgpu", feature = "cuda"))]
    {
        let kind = match name {
            #[cfg(feature = "wgpu")]
            "wgpu" => burn::tensor::DeviceType::Wgpu,
            #[cfg(feature = "cuda")]
            "cuda" => burn::tensor::DeviceType::Cuda,
            _ => return None,
        };
        Some(Device::enumerate(kind).into_iter().collect())
    }
    #[cfg(not(any(feature = "wgpu", feature = "cuda")))]
    {
        let _ = name;
        None
    }
}

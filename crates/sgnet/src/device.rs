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

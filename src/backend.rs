//! The backend training and evaluation run on, chosen by Cargo feature. When several are
//! enabled the first of ndarray, flex, wgpu, cuda, tch wins.

#[cfg(feature = "ndarray")]
mod chosen {
    pub type Compute = burn::backend::NdArray;
    pub const NAME: &str = "ndarray (CPU)";
}
#[cfg(all(feature = "flex", not(feature = "ndarray")))]
mod chosen {
    pub type Compute = burn::backend::Flex;
    pub const NAME: &str = "flex (CPU)";
}
#[cfg(all(feature = "wgpu", not(any(feature = "ndarray", feature = "flex"))))]
mod chosen {
    pub type Compute = burn::backend::Wgpu;
    pub const NAME: &str = "wgpu (GPU)";
}
#[cfg(all(
    feature = "cuda",
    not(any(feature = "ndarray", feature = "flex", feature = "wgpu"))
))]
mod chosen {
    pub type Compute = burn::backend::Cuda;
    pub const NAME: &str = "cuda (NVIDIA GPU)";
}
#[cfg(all(
    feature = "tch",
    not(any(
        feature = "ndarray",
        feature = "flex",
        feature = "wgpu",
        feature = "cuda"
    ))
))]
mod chosen {
    pub type Compute = burn::backend::LibTorch;
    pub const NAME: &str = "tch (LibTorch)";
}
#[cfg(not(any(
    feature = "ndarray",
    feature = "flex",
    feature = "wgpu",
    feature = "cuda",
    feature = "tch"
)))]
compile_error!("enable one backend feature: ndarray (default), flex, wgpu, cuda or tch");

/// The backend of tensors without autodiff (inference, evaluation).
pub use chosen::Compute;
/// Its name, for logs.
pub use chosen::NAME;
/// The backend training runs on.
pub type Training = burn::backend::Autodiff<Compute>;
/// The device both run on.
pub fn device() -> burn::tensor::Device<Compute> {
    Default::default()
}

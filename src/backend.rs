//! The backend training and evaluation run on, chosen by Cargo feature. When several are
//! enabled the first of ndarray, flex, wgpu, cuda, tch wins.

#[cfg(feature = "ndarray")]
mod chosen {
    pub type Compute = burn::backend::NdArray;
    pub const NAME: &str = "ndarray (CPU)";
    pub const NEEDS: &str = "nothing beyond the CPU";
}
#[cfg(all(feature = "flex", not(feature = "ndarray")))]
mod chosen {
    pub type Compute = burn::backend::Flex;
    pub const NAME: &str = "flex (CPU)";
    pub const NEEDS: &str = "nothing beyond the CPU";
}
#[cfg(all(feature = "wgpu", not(any(feature = "ndarray", feature = "flex"))))]
mod chosen {
    pub type Compute = burn::backend::Wgpu;
    pub const NAME: &str = "wgpu (GPU)";
    pub const NEEDS: &str = "a Vulkan driver (without a GPU, Mesa's software one, lavapipe: \
                             Debian's mesa-vulkan-drivers) and the Vulkan loader (libvulkan1)";
}
#[cfg(all(
    feature = "cuda",
    not(any(feature = "ndarray", feature = "flex", feature = "wgpu"))
))]
mod chosen {
    pub type Compute = burn::backend::Cuda;
    pub const NAME: &str = "cuda (NVIDIA GPU)";
    pub const NEEDS: &str = "an NVIDIA GPU with its driver and CUDA";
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
    pub const NEEDS: &str = "LibTorch";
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

/// The backend could not start its device (wgpu without a Vulkan driver, cuda without a GPU).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the {NAME} backend could not start its device ({reason}); it needs {needs}")]
pub struct Unavailable {
    /// What the backend said.
    pub reason: String,
    /// What the backend needs on this machine.
    pub needs: &'static str,
}

/// Starts the device once with a one-element tensor, so that a machine the backend cannot run
/// on gets an error instead of the backend's panic (GPU backends panic, some from their own
/// threads, when no adapter is found).
pub fn check() -> Result<(), Unavailable> {
    use std::sync::{Arc, Mutex};
    let first_panic = Arc::new(Mutex::new(None::<String>));
    let hook = std::panic::take_hook();
    {
        let first_panic = Arc::clone(&first_panic);
        // The first panic is the backend's own reason; those after it only say that its
        // thread died.
        std::panic::set_hook(Box::new(move |info| {
            let mut first = first_panic.lock().unwrap_or_else(|e| e.into_inner());
            if first.is_none() {
                let payload = info.payload();
                let text = payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "it panicked".to_string());
                *first = Some(text);
            }
        }));
    }
    let started = std::panic::catch_unwind(|| {
        burn::tensor::Tensor::<Compute, 1>::zeros([1], &device()).into_data()
    });
    std::panic::set_hook(hook);
    match started {
        Ok(_) => Ok(()),
        Err(_) => Err(Unavailable {
            reason: first_panic
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take()
                .unwrap_or_else(|| "it panicked".to_string()),
            needs: chosen::NEEDS,
        }),
    }
}

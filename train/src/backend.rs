//! The backend, chosen at run time (docs/architecture.md, "Workspace").

use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::Device;

use crate::error::{Result, TrainError};

/// The Burn backend that runs the networks, chosen at run time (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// Burn's flex CPU backend, the default (much faster on CPU than ndarray).
    #[default]
    Flex,
    /// Burn's ndarray CPU backend (deprecated in Burn; kept because users ask for it).
    Ndarray,
    /// wgpu on its default device (a GPU, or a software Vulkan such as lavapipe).
    Wgpu,
}

impl std::str::FromStr for Backend {
    type Err = TrainError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "flex" => Ok(Backend::Flex),
            "ndarray" => Ok(Backend::Ndarray),
            "wgpu" => Ok(Backend::Wgpu),
            _ => Err(TrainError::Config(format!(
                "backend `{s}` is not flex, ndarray or wgpu"
            ))),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::Wgpu => "wgpu",
        })
    }
}

impl Backend {
    /// The device, without autodiff.
    pub fn device(&self) -> Device {
        match self {
            Backend::Flex => Device::flex(),
            #[allow(deprecated)] // kept because users ask for it; flex is much faster on CPU
            Backend::Ndarray => Device::ndarray(),
            Backend::Wgpu => Device::wgpu(burn::prelude::DeviceKind::DefaultDevice),
        }
    }

    /// Runs `work`, and on flex on a thread of rayon's global pool while the pool's other
    /// threads stay awake; returns its result.
    ///
    /// burn-flex splits its larger operations with rayon, and a training step is hundreds of them
    /// with single-threaded work in between. Called from a thread outside the pool, each operation
    /// is handed to the pool while the caller sleeps on a lock; and a pool thread that finds no
    /// work for a few microseconds goes to sleep, so that the next operation must wake it through
    /// the kernel (7 % of a quickstart step's samples, in `futex_wake`) and, on a virtual machine,
    /// wait for the hypervisor to run it again. Here `work` runs on a pool thread, so that an
    /// operation's first share runs where it was called; and every other pool thread runs a loop
    /// that takes pending work the moment it appears, as OpenMP's threads spin between parallel
    /// regions. So the other cores are busy for as long as `work` runs.
    ///
    /// `work` must not wait for other threads that need the pool.
    pub fn run<R: Send>(self, work: impl FnOnce() -> R + Send) -> R {
        if self != Backend::Flex {
            return work();
        }
        /// Sets the flag when dropped, so that the loops end even if `work` panics (the scope
        /// waits for them before it passes the panic on).
        struct Done<'a>(&'a AtomicBool);
        impl Drop for Done<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Release);
            }
        }
        let done = &AtomicBool::new(false);
        rayon::scope(|scope| {
            let worker = rayon::current_thread_index();
            for _ in 1..rayon::current_num_threads() {
                scope.spawn(move |_| {
                    // A waiting `work` may pick this up on its own thread: there it must return at
                    // once, or `work` would never resume.
                    if rayon::current_thread_index() == worker {
                        return;
                    }
                    while !done.load(Ordering::Acquire) {
                        if rayon::yield_now() != Some(rayon::Yield::Executed) {
                            std::hint::spin_loop();
                        }
                    }
                });
            }
            let _done = Done(done);
            work()
        })
    }
}

//! The C ABI between gluemap and dynamic (`.so`) plugins — version 1.
//!
//! A plugin is a `cdylib` exporting one symbol, [`ENTRY_SYMBOL`] (`gluemap_plugin_entry`),
//! an `extern "C" fn() -> *const PluginDescriptor`. The descriptor says which ABI version it was
//! built for, its size (so later versions may append fields), its kind, its name, and
//! `create`/`destroy` functions for its state; `vtable` points at the kind-specific table
//! (v1 defines [`LossVTable`] for robust losses). Rules:
//!
//! * Everything crossing the boundary is `#[repr(C)]`; strings are NUL-terminated UTF-8;
//!   the plugin's configuration crosses as a TOML string.
//! * Errors are returned as a non-zero status (or a null state from `create`) with a message
//!   written into the host's [`ErrorBuffer`].
//! * **No panic may unwind across the boundary**: every entry point catches panics and turns
//!   them into an error. Plugins written in Rust get this for free from
//!   [`export_loss_plugin!`](crate::export_loss_plugin).
//! * The plugin owns and frees its state (`destroy`); the host never unloads a library.
//!
//! The full contract, with a C header equivalent, is in `docs/plugins.md`.

use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// The ABI version this host speaks. Bumped on any incompatible change.
pub const ABI_VERSION: u32 = 1;

/// The one symbol every plugin exports (NUL-terminated for `dlsym`).
pub const ENTRY_SYMBOL: &[u8] = b"gluemap_plugin_entry\0";

/// Plugin kinds: one per pipeline slot. v1 defines a vtable for `ROBUST_LOSS` only; the other
/// kinds are reserved numbers whose vtables are added together with their stages.
pub mod kind {
    pub const ROBUST_LOSS: u32 = 1;
    pub const FEATURE_EXTRACTOR: u32 = 2;
    pub const RETRIEVER: u32 = 3;
    pub const PAIR_SCORER: u32 = 4;
    pub const LOCAL_RECONSTRUCTOR: u32 = 5;
    pub const TRACKER: u32 = 6;
}

/// Status codes returned by plugin entry points.
pub mod status {
    pub const OK: i32 = 0;
    pub const ERROR: i32 = 1;
    pub const PANIC: i32 = 2;
}

/// A host-owned buffer the plugin writes an error message into (NUL-terminated, truncated
/// to `capacity − 1` bytes).
#[repr(C)]
pub struct ErrorBuffer {
    pub data: *mut c_char,
    pub capacity: usize,
}

impl ErrorBuffer {
    /// Writes `msg` (truncated) into the buffer. Safe to call with a null buffer.
    ///
    /// # Safety
    /// `buf` is null or points to a valid `ErrorBuffer` whose `data` has `capacity` bytes.
    pub unsafe fn write(buf: *mut ErrorBuffer, msg: &str) {
        let Some(buf) = (unsafe { buf.as_mut() }) else { return };
        if buf.data.is_null() || buf.capacity == 0 {
            return;
        }
        let bytes = msg.as_bytes();
        let n = bytes.len().min(buf.capacity - 1);
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf.data as *mut u8, n);
            *buf.data.add(n) = 0;
        }
    }
}

/// What `gluemap_plugin_entry` returns.
#[repr(C)]
pub struct PluginDescriptor {
    /// Must equal the host's [`ABI_VERSION`].
    pub abi_version: u32,
    /// `size_of::<PluginDescriptor>()` as the plugin saw it.
    pub struct_size: u32,
    /// One of [`kind`].
    pub kind: u32,
    /// The plugin's name, by which configs select it (NUL-terminated, static).
    pub name: *const c_char,
    /// One line of description (NUL-terminated, static).
    pub description: *const c_char,
    /// Creates the plugin state from a TOML string (its config table); null on error.
    pub create: unsafe extern "C" fn(config_toml: *const c_char, error: *mut ErrorBuffer) -> *mut c_void,
    /// Frees a state returned by `create`.
    pub destroy: unsafe extern "C" fn(state: *mut c_void),
    /// The kind-specific function table.
    pub vtable: *const c_void,
}

// The descriptor is immutable static data.
unsafe impl Sync for PluginDescriptor {}

/// Function table of a robust-loss plugin (Ceres semantics, see [`crate::optim::loss`]).
#[repr(C)]
pub struct LossVTable {
    pub struct_size: u32,
    /// Writes `[ρ(s), ρ'(s), ρ''(s)]` to `out` (3 doubles). Must be thread-safe for one state.
    pub evaluate: unsafe extern "C" fn(state: *const c_void, s: f64, out: *mut f64, error: *mut ErrorBuffer) -> i32,
}

unsafe impl Sync for LossVTable {}

/// What a Rust robust-loss plugin implements; [`export_loss_plugin!`](crate::export_loss_plugin)
/// generates the C ABI around it.
pub trait LossPlugin: Send + Sync + Sized + 'static {
    /// Builds the loss from its config table (e.g. `{ scale = 2.0 }`).
    fn create(config: &toml::Table) -> Result<Self, String>;
    /// `[ρ(s), ρ'(s), ρ''(s)]`.
    fn evaluate(&self, s: f64) -> Result<[f64; 3], String>;
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_string()
    }
}

/// `create` for a [`LossPlugin`]; used by the export macro.
///
/// # Safety
/// `config_toml` is null or a valid NUL-terminated string; `error` as in [`ErrorBuffer::write`].
pub unsafe extern "C" fn loss_create<T: LossPlugin>(
    config_toml: *const c_char,
    error: *mut ErrorBuffer,
) -> *mut c_void {
    let result = catch_unwind(AssertUnwindSafe(|| {
        let text = if config_toml.is_null() {
            ""
        } else {
            unsafe { CStr::from_ptr(config_toml) }.to_str().map_err(|e| format!("config is not UTF-8: {e}"))?
        };
        let table: toml::Table = toml::from_str(text).map_err(|e| format!("config is not valid TOML: {e}"))?;
        T::create(&table)
    }));
    match result {
        Ok(Ok(state)) => Box::into_raw(Box::new(state)) as *mut c_void,
        Ok(Err(msg)) => {
            unsafe { ErrorBuffer::write(error, &msg) };
            std::ptr::null_mut()
        }
        Err(payload) => {
            unsafe { ErrorBuffer::write(error, &format!("plugin panicked in create: {}", panic_message(&*payload))) };
            std::ptr::null_mut()
        }
    }
}

/// `destroy` for a [`LossPlugin`].
///
/// # Safety
/// `state` is null or was returned by [`loss_create::<T>`] and not yet destroyed.
pub unsafe extern "C" fn loss_destroy<T: LossPlugin>(state: *mut c_void) {
    if !state.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(state as *mut T) })));
    }
}

/// `evaluate` for a [`LossPlugin`].
///
/// # Safety
/// `state` was returned by [`loss_create::<T>`]; `out` points to 3 writable doubles.
pub unsafe extern "C" fn loss_evaluate<T: LossPlugin>(
    state: *const c_void,
    s: f64,
    out: *mut f64,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null() || out.is_null() {
        unsafe { ErrorBuffer::write(error, "null state or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    match catch_unwind(AssertUnwindSafe(|| plugin.evaluate(s))) {
        Ok(Ok(v)) => {
            unsafe { std::ptr::copy_nonoverlapping(v.as_ptr(), out, 3) };
            status::OK
        }
        Ok(Err(msg)) => {
            unsafe { ErrorBuffer::write(error, &msg) };
            status::ERROR
        }
        Err(payload) => {
            unsafe { ErrorBuffer::write(error, &format!("plugin panicked: {}", panic_message(&*payload))) };
            status::PANIC
        }
    }
}

/// Exports a [`LossPlugin`] type as a gluemap plugin: generates the descriptor, the vtable and the
/// `gluemap_plugin_entry` symbol. Use once per `cdylib`:
///
/// ```ignore
/// gluemap_core::export_loss_plugin!(GemanMcClure, c"geman_mcclure", c"Geman-McClure robust loss");
/// ```
#[macro_export]
macro_rules! export_loss_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        const _: () = {
            static GLUEMAP_LOSS_VTABLE: $crate::plugin::abi::LossVTable = $crate::plugin::abi::LossVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::LossVTable>() as u32,
                evaluate: $crate::plugin::abi::loss_evaluate::<$ty>,
            };
            static GLUEMAP_PLUGIN_DESCRIPTOR: $crate::plugin::abi::PluginDescriptor =
                $crate::plugin::abi::PluginDescriptor {
                    abi_version: $crate::plugin::abi::ABI_VERSION,
                    struct_size: ::std::mem::size_of::<$crate::plugin::abi::PluginDescriptor>() as u32,
                    kind: $crate::plugin::abi::kind::ROBUST_LOSS,
                    name: ($name as &'static ::std::ffi::CStr).as_ptr(),
                    description: ($description as &'static ::std::ffi::CStr).as_ptr(),
                    create: $crate::plugin::abi::loss_create::<$ty>,
                    destroy: $crate::plugin::abi::loss_destroy::<$ty>,
                    vtable: &GLUEMAP_LOSS_VTABLE as *const $crate::plugin::abi::LossVTable as *const ::std::ffi::c_void,
                };
            #[unsafe(no_mangle)]
            pub extern "C" fn gluemap_plugin_entry() -> *const $crate::plugin::abi::PluginDescriptor {
                &GLUEMAP_PLUGIN_DESCRIPTOR
            }
        };
    };
}

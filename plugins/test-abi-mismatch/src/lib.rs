//! Test fixture, not a real plugin: exports `gluemap_plugin_entry` with a descriptor that
//! claims ABI version 999, so the host's version check can be tested end to end.

use gluemap_core::plugin::abi::{ErrorBuffer, PluginDescriptor};
use std::ffi::{c_char, c_void};

unsafe extern "C" fn create(_cfg: *const c_char, _err: *mut ErrorBuffer) -> *mut c_void {
    std::ptr::null_mut()
}
unsafe extern "C" fn destroy(_state: *mut c_void) {}

static DESCRIPTOR: PluginDescriptor = PluginDescriptor {
    abi_version: 999,
    struct_size: std::mem::size_of::<PluginDescriptor>() as u32,
    kind: gluemap_core::plugin::abi::kind::ROBUST_LOSS,
    name: c"future_loss".as_ptr(),
    description: c"claims ABI version 999".as_ptr(),
    create,
    destroy,
    vtable: std::ptr::null(),
};

#[unsafe(no_mangle)]
pub extern "C" fn gluemap_plugin_entry() -> *const PluginDescriptor {
    &DESCRIPTOR
}

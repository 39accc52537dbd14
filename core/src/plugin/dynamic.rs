//! Loading `.so` plugins with libloading and adapting them to the stage traits.
//!
//! The host checks, in order: the file exists and loads; it exports [`abi::ENTRY_SYMBOL`];
//! the descriptor's `abi_version` equals [`abi::ABI_VERSION`] and its `struct_size` is at least
//! ours; the name is valid UTF-8; the kind is the one asked for. Libraries are never unloaded
//! (their code may still be referenced by states the pipeline holds).

use std::ffi::{c_char, c_void, CStr, CString};
use std::path::{Path, PathBuf};

use super::abi::{self, ErrorBuffer, LossVTable, PluginDescriptor};
use super::{PluginError, PluginKind};
use crate::optim::loss::{LossError, RobustLoss};

/// A loaded, validated plugin library.
pub struct LoadedPlugin {
    pub path: PathBuf,
    pub name: String,
    pub description: String,
    pub kind: PluginKind,
    descriptor: &'static PluginDescriptor,
}

impl std::fmt::Debug for LoadedPlugin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedPlugin")
            .field("path", &self.path)
            .field("name", &self.name)
            .field("kind", &self.kind)
            .finish()
    }
}

const ERROR_CAPACITY: usize = 1024;

fn call_with_error_buffer<R>(f: impl FnOnce(*mut ErrorBuffer) -> R) -> (R, String) {
    let mut storage = vec![0 as c_char; ERROR_CAPACITY];
    let mut buf = ErrorBuffer { data: storage.as_mut_ptr(), capacity: ERROR_CAPACITY };
    let r = f(&mut buf);
    let msg = unsafe { CStr::from_ptr(storage.as_ptr()) }.to_string_lossy().into_owned();
    (r, msg)
}

/// Loads and validates a plugin library.
pub fn load_plugin(path: &Path) -> Result<LoadedPlugin, PluginError> {
    if !path.exists() {
        return Err(PluginError::NotFound(path.to_path_buf()));
    }
    // SAFETY: loading a library runs its initializers; plugins are trusted code named by the user.
    let library = unsafe { libloading::Library::new(path) }
        .map_err(|e| PluginError::Load { path: path.to_path_buf(), message: e.to_string() })?;
    // Never unload: states and function pointers may outlive any handle we could keep.
    let library: &'static libloading::Library = Box::leak(Box::new(library));
    let entry: libloading::Symbol<'static, unsafe extern "C" fn() -> *const PluginDescriptor> =
        unsafe { library.get(abi::ENTRY_SYMBOL) }.map_err(|_| PluginError::MissingSymbol {
            path: path.to_path_buf(),
            symbol: String::from_utf8_lossy(&abi::ENTRY_SYMBOL[..abi::ENTRY_SYMBOL.len() - 1]).into_owned(),
        })?;
    let descriptor = unsafe { entry() };
    let Some(descriptor) = (unsafe { descriptor.as_ref() }) else {
        return Err(PluginError::Invalid {
            path: path.to_path_buf(),
            message: "entry returned a null descriptor".into(),
        });
    };
    if descriptor.abi_version != abi::ABI_VERSION {
        return Err(PluginError::AbiMismatch {
            path: path.to_path_buf(),
            found: descriptor.abi_version,
            expected: abi::ABI_VERSION,
        });
    }
    if (descriptor.struct_size as usize) < std::mem::size_of::<PluginDescriptor>() {
        return Err(PluginError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "descriptor is {} bytes, ABI v1 needs {}",
                descriptor.struct_size,
                std::mem::size_of::<PluginDescriptor>()
            ),
        });
    }
    let read_str = |p: *const c_char, what: &str| -> Result<String, PluginError> {
        if p.is_null() {
            return Err(PluginError::Invalid { path: path.to_path_buf(), message: format!("{what} is null") });
        }
        unsafe { CStr::from_ptr(p) }
            .to_str()
            .map(str::to_owned)
            .map_err(|_| PluginError::Invalid { path: path.to_path_buf(), message: format!("{what} is not UTF-8") })
    };
    let name = read_str(descriptor.name, "name")?;
    let description = read_str(descriptor.description, "description")?;
    let kind = PluginKind::from_abi(descriptor.kind).ok_or_else(|| PluginError::Invalid {
        path: path.to_path_buf(),
        message: format!("unknown plugin kind {}", descriptor.kind),
    })?;
    if descriptor.vtable.is_null() {
        return Err(PluginError::Invalid { path: path.to_path_buf(), message: "vtable is null".into() });
    }
    Ok(LoadedPlugin { path: path.to_path_buf(), name, description, kind, descriptor })
}

impl LoadedPlugin {
    /// Errors with [`PluginError::WrongKind`] unless this plugin fills `wanted`.
    pub fn expect_kind(&self, wanted: PluginKind) -> Result<(), PluginError> {
        if self.kind != wanted {
            return Err(PluginError::WrongKind {
                path: self.path.clone(),
                name: self.name.clone(),
                found: self.kind,
                expected: wanted,
            });
        }
        Ok(())
    }

    /// Instantiates a robust loss from this plugin with its config table.
    pub fn create_loss(&self, config: &toml::Table) -> Result<DynamicLoss, PluginError> {
        self.expect_kind(PluginKind::RobustLoss)?;
        let vtable = unsafe { &*(self.descriptor.vtable as *const LossVTable) };
        if (vtable.struct_size as usize) < std::mem::size_of::<LossVTable>() {
            return Err(PluginError::Invalid {
                path: self.path.clone(),
                message: "loss vtable too small for ABI v1".into(),
            });
        }
        let text = CString::new(toml::to_string(config).unwrap_or_default()).map_err(|_| PluginError::Invalid {
            path: self.path.clone(),
            message: "config contains a NUL byte".into(),
        })?;
        let (state, msg) = call_with_error_buffer(|err| unsafe { (self.descriptor.create)(text.as_ptr(), err) });
        if state.is_null() {
            return Err(PluginError::Create { name: self.name.clone(), message: msg });
        }
        Ok(DynamicLoss { name: self.name.clone(), state, vtable, destroy: self.descriptor.destroy })
    }
}

/// A robust loss implemented by a dynamic plugin, behind the [`RobustLoss`] trait.
pub struct DynamicLoss {
    name: String,
    state: *mut c_void,
    vtable: &'static LossVTable,
    destroy: unsafe extern "C" fn(*mut c_void),
}

// SAFETY: the ABI requires `evaluate` to be thread-safe on one state (see abi::LossVTable).
unsafe impl Send for DynamicLoss {}
unsafe impl Sync for DynamicLoss {}

impl RobustLoss for DynamicLoss {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError> {
        let mut out = [0.0f64; 3];
        let (code, msg) =
            call_with_error_buffer(|err| unsafe { (self.vtable.evaluate)(self.state, s, out.as_mut_ptr(), err) });
        if code == abi::status::OK {
            Ok(out)
        } else {
            Err(LossError {
                loss: self.name.clone(),
                message: if msg.is_empty() { format!("status {code}") } else { msg },
            })
        }
    }

    fn describe(&self) -> String {
        format!("{} (plugin)", self.name)
    }
}

impl Drop for DynamicLoss {
    fn drop(&mut self) {
        unsafe { (self.destroy)(self.state) };
    }
}

impl std::fmt::Debug for DynamicLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamicLoss").field("name", &self.name).finish()
    }
}

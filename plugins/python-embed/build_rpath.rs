//! Build script of the Python bridge plugins (`build = "../python-embed/build_rpath.rs"`): they
//! link libpython (they embed the interpreter); the library's folder goes into the
//! `.so`'s run path so that `dlopen` finds the interpreter it was built against (e.g. a pyenv
//! or conda one outside the loader's default paths) rather than another of the same soname.
fn main() {
    let config = pyo3_build_config::get();
    if let Some(dir) = &config.lib_dir {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}

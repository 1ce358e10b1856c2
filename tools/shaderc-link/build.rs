//! Debian 12's `libshaderc_combined.a` is not combined: it leaves glslang and
//! SPIRV-Tools symbols undefined. When the static archives that `libshaderc-dev`
//! brings (through its dependencies glslang-dev and spirv-tools) are present, tell
//! the linker to pull them in, plus the C++ runtime. (shaderc-sys's own dependency
//! link-cplusplus compiles a C++ stub, so a C++ compiler — Debian: g++ — is needed in
//! any case; it brings libstdc++'s link-time files.)
//! Anywhere else (a Vulkan SDK, a source build) this emits nothing.

use std::path::Path;

/// In dependency order (users first), as a single-pass linker would need them.
const ARCHIVES: &[&str] = &[
    "SPIRV",
    "glslang",
    "MachineIndependent",
    "OSDependent",
    "GenericCodeGen",
    "OGLCompiler",
    "SPIRV-Tools-opt",
    "SPIRV-Tools",
];

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=SHADERC_LIB_DIR");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if os != "linux" {
        return;
    }
    let arch = if arch == "x86" {
        "i386".to_owned()
    } else {
        arch
    };
    let dir = std::env::var("SHADERC_LIB_DIR").unwrap_or(format!("/usr/lib/{arch}-linux-gnu"));
    let dir = Path::new(&dir);
    // Only the Debian layout: the shaderc archive next to glslang's own archives.
    if !dir.join("libshaderc_combined.a").exists() || !dir.join("libglslang.a").exists() {
        return;
    }
    println!("cargo:rustc-link-search=native={}", dir.display());
    for name in ARCHIVES {
        if dir.join(format!("lib{name}.a")).exists() {
            println!("cargo:rustc-link-lib=static={name}");
        }
    }
    println!("cargo:rustc-link-lib=dylib=stdc++");
}

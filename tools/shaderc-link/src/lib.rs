//! Empty on purpose: this crate exists for its build script, which tells the linker
//! where Debian's static glslang and SPIRV-Tools archives are (see `build.rs`).
//!
//! `sparsevol`'s `build.rs` names [`LINKED`] so this crate, and with it the link
//! directives, become part of the build script binary.

/// Referenced by the dependent build script to keep this crate linked.
pub const LINKED: bool = true;

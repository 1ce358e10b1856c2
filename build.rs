//! Compiles `shaders/*.{vert,frag,comp}` to SPIR-V in `$OUT_DIR/<file>.spv` with shaderc.
//! `#include "x.glsl"` resolves against `shaders/`. Errors name the file and line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

// Keeps the link-helper crate (and with it Debian's static glslang/SPIRV-Tools link
// directives) in this build script's binary; see tools/shaderc-link/build.rs.
const _: bool = shaderc_link::LINKED;

fn main() -> ExitCode {
    println!("cargo:rerun-if-changed=shaders");
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let out = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default());
    let dir = manifest.join("shaders");
    match compile_all(&dir, &out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(errors) => {
            for e in errors {
                eprintln!("{e}");
            }
            ExitCode::FAILURE
        }
    }
}

fn compile_all(dir: &Path, out: &Path) -> Result<(), Vec<String>> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| vec![format!("{}: cannot list shaders: {e}", dir.display())])?;
    let mut sources: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| kind_of(p).is_some())
        .collect();
    sources.sort();
    for p in &sources {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    let compiler = shaderc::Compiler::new()
        .map_err(|e| vec![format!("shaderc: cannot create a compiler: {e}")])?;
    let mut errors = Vec::new();
    for src in &sources {
        if let Err(e) = compile_one(&compiler, dir, src, out) {
            errors.push(e);
        }
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors)
    }
}

fn kind_of(p: &Path) -> Option<shaderc::ShaderKind> {
    match p.extension()?.to_str()? {
        "vert" => Some(shaderc::ShaderKind::Vertex),
        "frag" => Some(shaderc::ShaderKind::Fragment),
        "comp" => Some(shaderc::ShaderKind::Compute),
        _ => None,
    }
}

fn compile_one(
    compiler: &shaderc::Compiler,
    dir: &Path,
    src: &Path,
    out: &Path,
) -> Result<(), String> {
    let name = src
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| format!("{}: file name is not UTF-8", src.display()))?;
    let text =
        std::fs::read_to_string(src).map_err(|e| format!("{}: cannot read: {e}", src.display()))?;
    let kind = kind_of(src).ok_or_else(|| format!("{}: unknown shader stage", src.display()))?;
    let mut options = shaderc::CompileOptions::new()
        .map_err(|e| format!("shaderc: cannot create compile options: {e}"))?;
    options.set_target_env(
        shaderc::TargetEnv::Vulkan,
        shaderc::EnvVersion::Vulkan1_3 as u32,
    );
    options.set_source_language(shaderc::SourceLanguage::GLSL);
    options.set_optimization_level(shaderc::OptimizationLevel::Performance);
    options.set_warnings_as_errors();
    options.set_generate_debug_info();
    let include_dir = dir.to_path_buf();
    options.set_include_callback(move |requested, _ty, requester, _depth| {
        let path = include_dir.join(requested);
        let content = std::fs::read_to_string(&path).map_err(|e| {
            format!(
                "{requester}: cannot include `{requested}` ({}): {e}",
                path.display()
            )
        })?;
        Ok(shaderc::ResolvedInclude {
            resolved_name: path.display().to_string(),
            content,
        })
    });
    // The input name is the full path, so shaderc's messages read `path:line: error: ...`.
    let input_name = src.display().to_string();
    let artifact = compiler
        .compile_into_spirv(&text, kind, &input_name, "main", Some(&options))
        .map_err(|e| format!("shader compilation failed:\n{e}"))?;
    if artifact.get_num_warnings() > 0 {
        println!(
            "cargo:warning={}",
            artifact.get_warning_messages().replace('\n', " | ")
        );
    }
    let dst = out.join(format!("{name}.spv"));
    std::fs::write(&dst, artifact.as_binary_u8())
        .map_err(|e| format!("{}: cannot write: {e}", dst.display()))
}

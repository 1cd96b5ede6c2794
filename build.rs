//! Compiles the GLSL compute kernels in kernels/ to SPIR-V with glslc and
//! embeds them: every kernel in three precision variants from the one source
//! (fp32; fp16 storage with fp32 arithmetic; fp16 storage and arithmetic),
//! selected by the macros of kernels/common.glsl.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Variant name and the macros that select it.
const VARIANTS: [(&str, &[&str]); 3] = [
    ("f32", &["VOPYD_FP16_STORAGE=0", "VOPYD_FP16_ARITH=0"]),
    ("f16s", &["VOPYD_FP16_STORAGE=1", "VOPYD_FP16_ARITH=0"]),
    ("f16a", &["VOPYD_FP16_STORAGE=1", "VOPYD_FP16_ARITH=1"]),
];

fn main() {
    let kernels = Path::new("kernels");
    println!("cargo:rerun-if-changed=kernels");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let glslc = std::env::var("GLSLC").unwrap_or_else(|_| "glslc".into());
    println!("cargo:rerun-if-env-changed=GLSLC");

    let mut sources: Vec<PathBuf> = std::fs::read_dir(kernels)
        .expect("kernels/ holds the compute shaders")
        .map(|e| e.expect("readable kernels/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "comp"))
        .collect();
    sources.sort();

    let mut table = String::from(
        "/// Embedded SPIR-V: (kernel name, [fp32, fp16 storage, fp16 storage + arithmetic]).\n\
         pub const KERNELS: &[(&str, [&[u8]; 3])] = &[\n",
    );
    for src in &sources {
        let name = src.file_stem().unwrap().to_str().unwrap().to_string();
        println!("cargo:rerun-if-changed={}", src.display());
        let mut files = Vec::new();
        for (variant, defines) in VARIANTS {
            let spv = out.join(format!("{name}.{variant}.spv"));
            let mut cmd = Command::new(&glslc);
            cmd.arg("--target-env=vulkan1.1")
                .arg("-O")
                .arg("-fshader-stage=compute")
                .arg("-I")
                .arg(kernels);
            for d in defines {
                cmd.arg(format!("-D{d}"));
            }
            cmd.arg(src).arg("-o").arg(&spv);
            let status = match cmd.status() {
                Ok(s) => s,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => panic!(
                    "\n\nglslc (the GLSL to SPIR-V compiler) was not found: it compiles the Vulkan \
                     kernels in kernels/. Install it with `apt-get install glslc` (Debian/Ubuntu) \
                     or from the Vulkan SDK, or point the GLSLC environment variable at it.\n\n"
                ),
                Err(e) => panic!("cannot run {glslc}: {e}"),
            };
            assert!(
                status.success(),
                "glslc failed on {} ({variant}); see its message above",
                src.display()
            );
            files.push(spv);
        }
        let _ = write!(table, "    ({name:?}, [");
        for f in &files {
            let _ = write!(table, "include_bytes!({:?}), ", f.display().to_string());
        }
        table.push_str("]),\n");
    }
    table.push_str("];\n");
    std::fs::write(out.join("kernels.rs"), table).expect("write kernels.rs");
}

//! `src/core` stays free of Vulkan: no file there mentions `ash`.

use std::path::Path;

fn visit(dir: &Path, hits: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).expect("src/core is readable") {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            visit(&path, hits);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path).expect("source is UTF-8");
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or("");
                let words = code.split(|c: char| !(c.is_alphanumeric() || c == '_'));
                if words
                    .into_iter()
                    .any(|w| w == "ash" || w == "gpu_allocator" || w == "vk")
                {
                    hits.push(format!("{}:{}: {}", path.display(), n + 1, line.trim()));
                }
            }
        }
    }
}

#[test]
fn core_does_not_use_ash() {
    let core = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/core");
    let mut hits = Vec::new();
    visit(&core, &mut hits);
    assert!(hits.is_empty(), "Vulkan in src/core:\n{}", hits.join("\n"));
}

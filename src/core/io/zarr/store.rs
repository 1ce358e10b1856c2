//! Where a Zarr hierarchy lives (a directory or an HTTP URL), its metadata documents,
//! and the identity key of one array for caches.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::Value;
use zarrs::storage::{ReadableStorageTraits, StoreKey};

use super::http::{HttpStore, Retry};
use crate::core::error::{Error, Result};

/// The storage `zarrs` reads through.
pub type Store = dyn ReadableStorageTraits;

/// A Zarr hierarchy's root.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    Dir(PathBuf),
    Http(String),
}

impl Location {
    /// `s` as a URL (`http://`, `https://`) or a directory path.
    pub fn parse(s: &str) -> Location {
        let lower = s.to_ascii_lowercase();
        if lower.starts_with("http://") || lower.starts_with("https://") {
            Location::Http(s.trim_end_matches('/').to_string())
        } else {
            Location::Dir(PathBuf::from(s))
        }
    }

    /// The path or URL, for messages.
    pub fn describe(&self) -> String {
        match self {
            Location::Dir(p) => p.display().to_string(),
            Location::Http(u) => u.clone(),
        }
    }

    /// The path or URL of `key` under the root, for messages.
    pub fn of_key(&self, key: &str) -> String {
        match self {
            Location::Dir(p) => p.join(key).display().to_string(),
            Location::Http(u) => format!("{u}/{key}"),
        }
    }

    /// What errors carry as their path.
    pub fn path(&self) -> PathBuf {
        PathBuf::from(self.describe())
    }

    /// Opens the store.
    pub fn open(&self) -> Result<Arc<Store>> {
        match self {
            Location::Dir(p) => {
                let meta = std::fs::metadata(p).map_err(|e| Error::io(p, e))?;
                if !meta.is_dir() {
                    return Err(Error::format(
                        p,
                        "zarr",
                        "is not a directory; a Zarr store is a directory holding zarr.json \
                         (Zarr v3) or .zgroup/.zarray (Zarr v2)",
                    ));
                }
                let store = zarrs::filesystem::FilesystemStore::new(p)
                    .map_err(|e| Error::format(p, "zarr", format!("cannot open the store: {e}")))?;
                Ok(Arc::new(store))
            }
            Location::Http(u) => {
                if u.to_ascii_lowercase().starts_with("https://") && !cfg!(feature = "https") {
                    return Err(Error::format(
                        u,
                        "url",
                        "https:// needs sparsevol built with `--features https` (TLS); plain \
                         http:// works in every build",
                    ));
                }
                Ok(Arc::new(HttpStore::new(u, Retry::default())))
            }
        }
    }
}

/// True when `path` names a Zarr hierarchy: an `http(s)://` URL, a name ending in
/// `.zarr`, or a directory holding Zarr metadata.
pub fn is_zarr(path: &Path) -> bool {
    let s = path.to_string_lossy();
    if matches!(Location::parse(&s), Location::Http(_)) {
        return true;
    }
    let name = s.trim_end_matches('/').to_ascii_lowercase();
    if name.ends_with(".zarr") {
        return true;
    }
    path.is_dir()
        && ["zarr.json", ".zgroup", ".zarray", ".zattrs"]
            .iter()
            .any(|f| path.join(f).is_file())
}

/// A node's metadata documents as read (for the identity hash) and parsed.
pub struct NodeMeta {
    /// `zarr.json` (v3) or `.zgroup`/`.zarray` and `.zattrs` (v2), raw.
    pub raw: Vec<(String, Vec<u8>)>,
    pub kind: NodeKind,
    /// The user attributes (v3 `attributes`, v2 `.zattrs`); `{}` when none.
    pub attrs: Value,
    /// v3 `dimension_names`, when given.
    pub dimension_names: Option<Vec<String>>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeKind {
    Group,
    Array,
}

fn get(store: &Store, loc: &Location, key: &str) -> Result<Option<Vec<u8>>> {
    let k = StoreKey::new(key)
        .map_err(|e| Error::format(loc.path(), key, format!("invalid store key: {e}")))?;
    store
        .get(&k)
        .map(|b| b.map(|b| b.to_vec()))
        .map_err(|e| Error::format(loc.of_key(key), "read", e.to_string()))
}

fn json(loc: &Location, key: &str, bytes: &[u8]) -> Result<Value> {
    serde_json::from_slice(bytes)
        .map_err(|e| Error::format(loc.of_key(key), "json", format!("not valid JSON: {e}")))
}

/// Reads the metadata of the node at `prefix` (`""` for the root, else `a/b/`).
pub fn node_meta(store: &Store, loc: &Location, prefix: &str) -> Result<NodeMeta> {
    let v3 = format!("{prefix}zarr.json");
    if let Some(bytes) = get(store, loc, &v3)? {
        let doc = json(loc, &v3, &bytes)?;
        let kind = match doc.get("node_type").and_then(Value::as_str) {
            Some("group") => NodeKind::Group,
            Some("array") => NodeKind::Array,
            other => {
                return Err(Error::format(
                    loc.of_key(&v3),
                    "node_type",
                    format!("{other:?}; expected \"group\" or \"array\""),
                ));
            }
        };
        let dimension_names = doc
            .get("dimension_names")
            .and_then(Value::as_array)
            .and_then(|a| {
                a.iter()
                    .map(|n| n.as_str().map(str::to_string))
                    .collect::<Option<Vec<_>>>()
            });
        return Ok(NodeMeta {
            attrs: doc
                .get("attributes")
                .cloned()
                .unwrap_or(Value::Object(Default::default())),
            raw: vec![(v3, bytes)],
            kind,
            dimension_names,
        });
    }
    let mut raw = Vec::new();
    let mut kind = None;
    for (f, k) in [(".zarray", NodeKind::Array), (".zgroup", NodeKind::Group)] {
        let key = format!("{prefix}{f}");
        if let Some(bytes) = get(store, loc, &key)? {
            json(loc, &key, &bytes)?;
            raw.push((key, bytes));
            kind.get_or_insert(k);
        }
    }
    let zattrs = format!("{prefix}.zattrs");
    let attrs = match get(store, loc, &zattrs)? {
        Some(bytes) => {
            let v = json(loc, &zattrs, &bytes)?;
            raw.push((zattrs, bytes));
            v
        }
        None => Value::Object(Default::default()),
    };
    // A v2 root group written without .zgroup but with OME attributes still reads; an
    // array directory with only .zattrs has lost its .zarray.
    let kind = match kind {
        Some(k) => k,
        None if prefix.is_empty() && raw.iter().any(|(k, _)| k.ends_with(".zattrs")) => {
            NodeKind::Group
        }
        None => {
            let at = if prefix.is_empty() {
                loc.describe()
            } else {
                loc.of_key(prefix.trim_end_matches('/'))
            };
            return Err(Error::format(
                at,
                "zarr.json",
                "missing: no zarr.json (Zarr v3) and no .zarray/.zgroup (Zarr v2) here, so \
                 this is not a Zarr array or group",
            ));
        }
    };
    Ok(NodeMeta {
        raw,
        kind,
        attrs,
        dimension_names: None,
    })
}

/// FNV-1a, 64 bit: a hash that stays the same across Rust releases (cache keys).
pub fn fnv1a(h: u64, bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

/// The FNV-1a offset basis.
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// The identity of one array: location, array path, a hash of the metadata documents
/// read, and for a directory the number, total size and latest modification time of
/// the array's files (so rewriting a chunk changes it).
pub fn identity(loc: &Location, array_prefix: &str, metas: &[&NodeMeta]) -> String {
    let mut h = FNV_START;
    for m in metas {
        for (k, b) in &m.raw {
            h = fnv1a(h, k.as_bytes());
            h = fnv1a(h, b);
        }
    }
    match loc {
        Location::Dir(p) => {
            let root = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
            let (files, bytes, mtime) = walk(&root.join(array_prefix.trim_end_matches('/')));
            format!(
                "zarr:{}#{}:meta={h:016x}:files={files}:bytes={bytes}:mtime={mtime}",
                root.display(),
                array_prefix.trim_end_matches('/')
            )
        }
        Location::Http(u) => format!(
            "zarr:{u}#{}:meta={h:016x}",
            array_prefix.trim_end_matches('/')
        ),
    }
}

/// (files, bytes, latest mtime in ns) under `dir`, recursively.
fn walk(dir: &Path) -> (u64, u64, u128) {
    let (mut files, mut bytes, mut mtime) = (0u64, 0u64, 0u128);
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let Ok(meta) = e.metadata() else { continue };
            if meta.is_dir() {
                stack.push(e.path());
            } else {
                files += 1;
                bytes += meta.len();
                if let Ok(t) = meta.modified()
                    && let Ok(d) = t.duration_since(std::time::UNIX_EPOCH)
                {
                    mtime = mtime.max(d.as_nanos());
                }
            }
        }
    }
    (files, bytes, mtime)
}

//! A read-only Zarr store over plain HTTP(S) GETs: what `zarrs` reads through its
//! storage trait when `--input` is an `http://` URL.
//!
//! Why our own store and not `zarrs_http`/`object_store`: those pull in reqwest, tokio
//! and hyper (minutes of compile time on small machines); a store is four methods, and
//! `ureq` is a small blocking client. Plain HTTP is built in; TLS (`https://`) needs
//! the crate's `https` feature (rustls).
//!
//! Failures: a 404 is a missing key (for a chunk, Zarr's fill value; for metadata, the
//! reader says which file is missing); any other failure (connection, 5xx, a body that
//! ends early) is retried with exponential backoff and then reported with the URL and
//! the status, so that the reader names the chunk. Range requests are used for
//! partial reads (sharded arrays); a server that ignores `Range` and sends the whole
//! body (Python's `http.server`) is handled by slicing locally.

use std::time::Duration;

use zarrs::storage::byte_range::{ByteRange, ByteRangeIterator};
use zarrs::storage::{
    Bytes, MaybeBytes, MaybeBytesIterator, ReadableStorageTraits, StorageError, StoreKey,
};

/// How often a failed request is tried in all, and the first backoff (doubled each
/// retry).
#[derive(Clone, Copy, Debug)]
pub struct Retry {
    pub attempts: u32,
    pub first_backoff: Duration,
}

impl Default for Retry {
    fn default() -> Self {
        Retry {
            attempts: 4,
            first_backoff: Duration::from_millis(200),
        }
    }
}

/// A Zarr store rooted at an HTTP URL.
pub struct HttpStore {
    base: String,
    agent: ureq::Agent,
    retry: Retry,
}

impl HttpStore {
    /// A store for the hierarchy at `base` (`http://host/path/image.ome.zarr`).
    pub fn new(base: &str, retry: Retry) -> Self {
        let config = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)))
            .build();
        HttpStore {
            base: base.trim_end_matches('/').to_string(),
            agent: ureq::Agent::new_with_config(config),
            retry,
        }
    }

    /// The URL of `key`.
    pub fn url(&self, key: &str) -> String {
        format!("{}/{}", self.base, key)
    }

    /// GETs `key` (optionally a byte range): `None` on 404. Retries other failures.
    fn fetch(&self, key: &StoreKey, range: Option<&ByteRange>) -> Result<MaybeBytes, StorageError> {
        let url = self.url(key.as_str());
        let mut last = String::new();
        let mut backoff = self.retry.first_backoff;
        for attempt in 1..=self.retry.attempts.max(1) {
            match self.try_fetch(&url, range) {
                Ok(Fetched::Found(b)) => return Ok(Some(b)),
                Ok(Fetched::Missing) => return Ok(None),
                Err(Failure::Final(e)) => return Err(StorageError::Other(e)),
                Err(Failure::Transient(e)) => last = e,
            }
            if attempt < self.retry.attempts {
                std::thread::sleep(backoff);
                backoff *= 2;
            }
        }
        Err(StorageError::Other(format!(
            "GET {url} failed after {} attempts: {last}",
            self.retry.attempts.max(1)
        )))
    }

    fn try_fetch(&self, url: &str, range: Option<&ByteRange>) -> Result<Fetched, Failure> {
        let mut req = self.agent.get(url);
        let header = range.and_then(range_header);
        if let Some(h) = &header {
            req = req.header("Range", h);
        }
        let mut resp = req
            .call()
            .map_err(|e| Failure::Transient(format!("GET {url}: {e}")))?;
        let status = resp.status().as_u16();
        match status {
            404 | 410 => return Ok(Fetched::Missing),
            200 | 206 => {}
            s if s >= 500 || s == 429 || s == 408 => {
                return Err(Failure::Transient(format!("GET {url}: HTTP status {s}")));
            }
            s => return Err(Failure::Final(format!("GET {url}: HTTP status {s}"))),
        }
        let expected = resp.body().content_length();
        let body = resp
            .body_mut()
            .with_config()
            .limit(u64::MAX)
            .read_to_vec()
            .map_err(|e| Failure::Transient(format!("GET {url}: reading the body: {e}")))?;
        if let Some(n) = expected
            && n != body.len() as u64
        {
            return Err(Failure::Transient(format!(
                "GET {url}: body ended after {} of {n} bytes",
                body.len()
            )));
        }
        let bytes = match (range, status) {
            // The server sent the whole value: cut the range out here.
            (Some(r), 200) => {
                slice(body, r).map_err(|e| Failure::Final(format!("GET {url}: {e}")))?
            }
            _ => body,
        };
        Ok(Fetched::Found(Bytes::from(bytes)))
    }
}

enum Fetched {
    Found(Bytes),
    Missing,
}

enum Failure {
    /// Worth retrying (connection, server error, short body).
    Transient(String),
    /// Retrying cannot help (403, 400, a range outside the value).
    Final(String),
}

/// The `Range` header of `r`; `None` for the whole value.
fn range_header(r: &ByteRange) -> Option<String> {
    match *r {
        ByteRange::FromStart(0, None) => None,
        ByteRange::FromStart(off, None) => Some(format!("bytes={off}-")),
        ByteRange::FromStart(off, Some(len)) => {
            Some(format!("bytes={off}-{}", off + len.max(1) - 1))
        }
        ByteRange::Suffix(len) => Some(format!("bytes=-{len}")),
    }
}

/// `r` of a whole value.
fn slice(mut body: Vec<u8>, r: &ByteRange) -> Result<Vec<u8>, String> {
    let n = body.len() as u64;
    let (start, end) = match *r {
        ByteRange::FromStart(off, None) => (off, n),
        ByteRange::FromStart(off, Some(len)) => (off, off.saturating_add(len)),
        ByteRange::Suffix(len) => (n.saturating_sub(len), n),
    };
    if start > end || end > n || (matches!(r, ByteRange::Suffix(l) if *l > n)) {
        return Err(format!(
            "byte range {start}..{end} is outside the {n}-byte value (truncated file?)"
        ));
    }
    body.truncate(end as usize);
    body.drain(..start as usize);
    Ok(body)
}

impl ReadableStorageTraits for HttpStore {
    fn get(&self, key: &StoreKey) -> Result<MaybeBytes, StorageError> {
        self.fetch(key, None)
    }

    fn get_partial_many<'a>(
        &'a self,
        key: &StoreKey,
        byte_ranges: ByteRangeIterator<'a>,
    ) -> Result<MaybeBytesIterator<'a>, StorageError> {
        let mut out = Vec::new();
        for r in byte_ranges {
            match self.fetch(key, Some(&r))? {
                Some(b) => out.push(Ok(b)),
                None => return Ok(None),
            }
        }
        Ok(Some(Box::new(out.into_iter())))
    }

    fn size_key(&self, key: &StoreKey) -> Result<Option<u64>, StorageError> {
        Ok(self.fetch(key, None)?.map(|b| b.len() as u64))
    }

    fn supports_get_partial(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_become_headers_and_local_slices() {
        assert_eq!(range_header(&ByteRange::FromStart(0, None)), None);
        assert_eq!(
            range_header(&ByteRange::FromStart(4, Some(3))).as_deref(),
            Some("bytes=4-6")
        );
        assert_eq!(
            range_header(&ByteRange::Suffix(16)).as_deref(),
            Some("bytes=-16")
        );
        let body: Vec<u8> = (0..10).collect();
        assert_eq!(
            slice(body.clone(), &ByteRange::FromStart(4, Some(3))).unwrap(),
            vec![4, 5, 6]
        );
        assert_eq!(
            slice(body.clone(), &ByteRange::Suffix(2)).unwrap(),
            vec![8, 9]
        );
        assert!(slice(body.clone(), &ByteRange::Suffix(11)).is_err());
        assert!(slice(body, &ByteRange::FromStart(8, Some(5))).is_err());
    }
}

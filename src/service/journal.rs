//! The session store's journal: batches of changes appended with one `write` each, read back at start up to the first torn or damaged batch.
//!
//! A batch is framed as its length (4 bytes, little-endian), an 8-byte tag (the first bytes of
//! SHA-256 over the length and the body) and the body. A server killed in the middle of an
//! append leaves at most its last frame short; a frame whose tag does not match is damage.
//! Either way the read stops there and says how many bytes it left: nothing after a bad frame
//! was ever acknowledged as a whole, since batches are acknowledged in the order written.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// Length of a frame's header: the body's length and its tag.
const HEADER: usize = 4 + TAG;
const TAG: usize = 8;

/// Largest body a frame may claim; a longer one is damage, not a batch.
const MAX_BODY: usize = 1 << 30;

fn tag(len: [u8; 4], body: &[u8]) -> [u8; TAG] {
    let mut h = Sha256::new();
    h.update(b"journal\0");
    h.update(len);
    h.update(body);
    let mut out = [0; TAG];
    out.copy_from_slice(&h.finalize()[..TAG]);
    out
}

/// The journal file of the store at `store`: `<store>.log`.
pub(super) fn path_for(store: &Path) -> PathBuf {
    let mut name = store.as_os_str().to_owned();
    name.push(".log");
    PathBuf::from(name)
}

/// Where a journal goes while its changes are being committed, so that changes made meanwhile
/// go to a fresh one: `<store>.log.old`. A start replays it before the journal.
pub(super) fn old_path_for(store: &Path) -> PathBuf {
    let mut name = path_for(store).into_os_string();
    name.push(".old");
    PathBuf::from(name)
}

/// Removes the journal at `path`; one that is not there is already removed.
pub(super) fn remove(path: &Path) -> std::io::Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        other => other,
    }
}

/// What a journal held when it was read.
#[derive(Debug, Default, PartialEq)]
pub(super) struct Contents {
    /// The bodies of its whole, intact frames, in the order written.
    pub batches: Vec<Vec<u8>>,
    /// Bytes after the last intact frame (a torn append, or damage), left unread.
    pub dropped: u64,
}

/// Reads the journal at `path`; a missing file holds nothing.
pub(super) fn read(path: &Path) -> std::io::Result<Contents> {
    let mut bytes = Vec::new();
    match File::open(path) {
        Ok(mut f) => {
            f.read_to_end(&mut bytes)?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Contents::default()),
        Err(e) => return Err(e),
    }
    let mut out = Contents::default();
    let mut at = 0;
    while at < bytes.len() {
        let Some(header) = bytes.get(at..at + HEADER) else { break };
        let len: [u8; 4] = header[..4].try_into().expect("four bytes");
        let n = u32::from_le_bytes(len) as usize;
        if n > MAX_BODY {
            break;
        }
        let Some(body) = bytes.get(at + HEADER..at + HEADER + n) else { break };
        if header[4..] != tag(len, body) {
            break;
        }
        out.batches.push(body.to_vec());
        at += HEADER + n;
    }
    out.dropped = (bytes.len() - at) as u64;
    Ok(out)
}

/// The frame of one batch `body`, ready to [`append`](Journal::append).
pub(super) fn frame(body: &[u8]) -> Result<Vec<u8>, String> {
    let len = u32::try_from(body.len())
        .ok()
        .filter(|&n| n as usize <= MAX_BODY)
        .ok_or_else(|| format!("a batch of {} bytes is too large for the journal", body.len()))?;
    let len = len.to_le_bytes();
    let mut frame = Vec::with_capacity(HEADER + body.len());
    frame.extend_from_slice(&len);
    frame.extend_from_slice(&tag(len, body));
    frame.extend_from_slice(body);
    Ok(frame)
}

/// An open journal, appended to.
#[derive(Debug)]
pub(super) struct Journal {
    file: File,
}

impl Journal {
    /// Opens the journal at `path` for appending, creating it when missing. The caller has
    /// already restricted the file to its owner.
    pub(super) fn open(path: &Path) -> std::io::Result<Self> {
        Ok(Self { file: OpenOptions::new().create(true).append(true).open(path)? })
    }

    /// Appends one [`frame`] in a single `write`: once it returns, the batch is the kernel's
    /// and survives this process.
    pub(super) fn append(&mut self, frame: &[u8]) -> std::io::Result<()> {
        self.file.write_all(frame)
    }

}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("payload-mpc-journal-{}-{name}.log", std::process::id()));
        let _ = std::fs::remove_file(&p);
        p
    }

    #[test]
    fn batches_come_back_in_order() {
        let path = temp("order");
        assert_eq!(read(&path).unwrap(), Contents::default(), "a missing journal holds nothing");
        let mut j = Journal::open(&path).unwrap();
        for body in [&b"first"[..], b"", b"third batch"] {
            j.append(&frame(body).unwrap()).unwrap();
        }
        let got = read(&path).unwrap();
        assert_eq!(got.batches, vec![b"first".to_vec(), vec![], b"third batch".to_vec()]);
        assert_eq!(got.dropped, 0);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_torn_or_damaged_frame_ends_the_read_and_is_counted() {
        let path = temp("torn");
        let mut j = Journal::open(&path).unwrap();
        j.append(&frame(b"kept").unwrap()).unwrap();
        j.append(&frame(b"the torn one").unwrap()).unwrap();
        let whole = std::fs::read(&path).unwrap();
        let first = HEADER + 4;
        // Cut anywhere inside the second frame: the first still comes back, the rest is counted.
        for cut in first..whole.len() {
            std::fs::write(&path, &whole[..cut]).unwrap();
            let got = read(&path).unwrap();
            assert_eq!(got.batches, vec![b"kept".to_vec()], "cut at {cut}");
            assert_eq!(got.dropped, (cut - first) as u64, "cut at {cut}");
        }
        // A changed byte in the second frame's body or tag, or a length past the end.
        for at in [first + 5, first + HEADER + 2, first] {
            let mut bad = whole.clone();
            bad[at] ^= 0x40;
            std::fs::write(&path, &bad).unwrap();
            let got = read(&path).unwrap();
            assert_eq!(got.batches, vec![b"kept".to_vec()], "byte {at} changed");
            assert_eq!(got.dropped, (whole.len() - first) as u64);
        }
        let _ = std::fs::remove_file(&path);
    }
}

//! Which received reply is the one a client waits for, and session ids.
//!
//! A reply is taken only if it carries the client's session and the seq of the request
//! waited for; any other is dropped (a reply to a client that left with requests queued,
//! or to an earlier request that timed out). A reply of another protocol version is
//! an error: past the version-stable prefix its layout is unknown.

use crate::protocol::{MAGIC, PROTOCOL_VERSION, ResponseHeader};

/// A fresh nonzero session id: a hash, keyed by the process's random `RandomState`, of
/// this client's node id, the process id and the time.
pub fn new_session_id(node_id: u128) -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(node_id);
    h.write_u32(std::process::id());
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    h.write_u128(now.as_nanos());
    h.finish().max(1)
}

/// What a received reply is to the request waited for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Its reply.
    Mine,
    /// Another session's, or another request's of this session: drop it.
    Foreign,
    /// From a server of another protocol version.
    OtherVersion,
}

pub fn verdict(rh: &ResponseHeader, session: u64, seq: u64) -> Verdict {
    if rh.magic != MAGIC {
        Verdict::Foreign
    } else if rh.version != PROTOCOL_VERSION {
        Verdict::OtherVersion
    } else if rh.session != session || rh.seq != seq {
        Verdict::Foreign
    } else {
        Verdict::Mine
    }
}

//! Which received reply is the one a client waits for, and session ids.
//!
//! A reply is taken only if it carries the client's session and the seq of the request
//! waited for; any other is dropped (a reply to a client that left with requests queued,
//! or to an earlier request that timed out). A reply of another protocol version is
//! an error: past the version-stable prefix its layout is unknown.

use crate::protocol::{MAGIC, PROTOCOL_VERSION, ResponseHeader};

/// A fresh nonzero session id: a hash, keyed by the process's random `RandomState`, of
/// this client's node id, the process id and the time.
pub(crate) fn new_session_id(node_id: u128) -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(node_id);
    h.write_u32(std::process::id());
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    h.write_u128(now.as_nanos());
    h.finish().max(1)
}

/// What a received reply is to the request waited for.
pub(crate) enum Verdict {
    /// Its reply.
    Mine,
    /// Another session's, or another request's of this session: drop it.
    Foreign,
    /// From a server of another protocol version.
    OtherVersion,
}

pub(crate) fn verdict(rh: &ResponseHeader, session: u64, seq: u64) -> Verdict {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::ResponseHeader;

    fn reply(session: u64, seq: u64) -> ResponseHeader {
        ResponseHeader { magic: MAGIC, version: PROTOCOL_VERSION, session, seq, ..ResponseHeader::default() }
    }

    #[test]
    fn only_this_sessions_reply_to_this_request_is_taken() {
        assert!(matches!(verdict(&reply(7, 3), 7, 3), Verdict::Mine));
        // Another session's reply with the same seq (a client that left with requests
        // queued numbered them from 1 too), and an earlier reply of this session.
        assert!(matches!(verdict(&reply(8, 3), 7, 3), Verdict::Foreign));
        assert!(matches!(verdict(&reply(7, 2), 7, 3), Verdict::Foreign));
        assert!(matches!(verdict(&ResponseHeader { magic: 0, ..reply(7, 3) }, 7, 3), Verdict::Foreign));
        // A server of another version: its layout past the fixed prefix is unknown.
        assert!(matches!(verdict(&ResponseHeader { version: 1, ..reply(0, 3) }, 7, 3), Verdict::OtherVersion));
    }

    #[test]
    fn session_ids_are_nonzero_and_fresh() {
        let a = new_session_id(1);
        let b = new_session_id(1);
        assert!(a != 0 && b != 0 && a != b);
    }
}

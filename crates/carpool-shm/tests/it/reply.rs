//! Which received reply a client takes (`carpool_shm::reply`), and session ids.
use carpool_shm::protocol::{MAGIC, PROTOCOL_VERSION, ResponseHeader};
use carpool_shm::reply::*;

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

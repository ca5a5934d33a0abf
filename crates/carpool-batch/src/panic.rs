//! The text of a caught panic, the one way every crate of carpool reads a panic payload
//! (the engine's pool, the shared-memory server, the Python and C boundaries).

use std::any::Any;

/// The message of a caught panic payload (`catch_unwind`'s `Err`): the `&str` or
/// `String` that `panic!` formatted, or a fixed note for a payload of another type
/// (`std::panic::panic_any`).
pub fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic with a payload that is not a string".to_owned()
    }
}

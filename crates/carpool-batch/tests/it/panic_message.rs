//! [`carpool_batch::panic_message`], the text of a caught panic for every front end.

use std::panic::{AssertUnwindSafe, catch_unwind};

use carpool_batch::panic_message;

#[test]
fn a_panics_text_is_its_message_whatever_its_payload() {
    let literal = catch_unwind(|| panic!("a literal")).unwrap_err();
    assert_eq!(panic_message(&*literal), "a literal");
    let n = 7;
    let formatted = catch_unwind(AssertUnwindSafe(|| panic!("formatted {n}"))).unwrap_err();
    assert_eq!(panic_message(&*formatted), "formatted 7");
    let owned = catch_unwind(|| std::panic::panic_any(String::from("an owned string"))).unwrap_err();
    assert_eq!(panic_message(&*owned), "an owned string");
    let other = catch_unwind(|| std::panic::panic_any(42u32)).unwrap_err();
    assert_eq!(panic_message(&*other), "a panic with a payload that is not a string");
}

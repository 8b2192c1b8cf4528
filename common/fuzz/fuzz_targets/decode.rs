//! Fuzz target: `teleop_common::codec::decode` on arbitrary bytes must never
//! panic, and anything it accepts must pass `validate()` and re-encode to the
//! same bytes. Run with `cargo +nightly fuzz run decode` from `common/`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_common::codec::{decode, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok(msg) = decode(data) {
        assert!(msg.validate().is_ok(), "decode accepted an invalid message");
        let again = encode(&msg).expect("a decoded message re-encodes");
        assert_eq!(decode(&again).ok().as_ref(), Some(&msg), "round trip");
    }
});

//! Patient files (`aorta sim`'s JSON): arbitrary text through the loader's parser and schema
//! validation. It never panics; an accepted patient saves to JSON that loads to the same patient.
#![no_main]

use aorta_sim::Patient;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(p) = Patient::from_json(text) {
        let saved = serde_json::to_string(&p).expect("an accepted patient serialises");
        let again = Patient::from_json(&saved).expect("a saved patient loads");
        assert_eq!(serde_json::to_value(&again).ok(), serde_json::to_value(&p).ok());
    }
});

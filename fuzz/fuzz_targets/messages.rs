//! Every wire message: arbitrary bytes through the decoder every subscriber uses
//! (`aorta_proto::decode`: size limit, protobuf, validation). It never panics; what it accepts
//! encodes again (the publisher's validation agrees) and decodes to the same message.
#![no_main]

use aorta_proto::{Topic, WireMessage, decode, encode, v1};
use libfuzzer_sys::fuzz_target;

fn round_trip<M: WireMessage + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    if let Ok(m) = decode::<M>(bytes) {
        let again = encode(&m).expect("a decoded message validates for the publisher too");
        assert_eq!(decode::<M>(&again).expect("re-encoded message decodes"), m);
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else { return };
    match Topic::ALL[usize::from(which) % Topic::ALL.len()] {
        Topic::RobotState => round_trip::<v1::RobotState>(bytes),
        Topic::TwistCommand => round_trip::<v1::TwistCommand>(bytes),
        Topic::ImpedanceTarget => round_trip::<v1::ImpedanceTarget>(bytes),
        Topic::UltrasoundFrame => round_trip::<v1::UltrasoundFrame>(bytes),
        Topic::UltrasoundPreview => round_trip::<v1::UltrasoundPreview>(bytes),
        Topic::AortaMeasurement => round_trip::<v1::AortaMeasurement>(bytes),
        Topic::ReferenceTrajectory => round_trip::<v1::ReferenceTrajectory>(bytes),
        Topic::ExamStatus => round_trip::<v1::ExamStatus>(bytes),
        Topic::ExamCommand => {
            round_trip::<v1::ExamCommand>(bytes);
            round_trip::<v1::ExamReply>(bytes);
        }
        Topic::ExamReport => round_trip::<v1::ExamReport>(bytes),
        Topic::HumanCapsules => round_trip::<v1::HumanState>(bytes),
        Topic::SafetyStatus => round_trip::<v1::SafetyStatus>(bytes),
        Topic::MpcDiagnostics => round_trip::<v1::MpcDiagnostics>(bytes),
        Topic::EStop => round_trip::<v1::EStop>(bytes),
        Topic::RobotDiagnostics => round_trip::<v1::RobotDiagnostics>(bytes),
        Topic::ScannerSettings => round_trip::<v1::ScannerSettings>(bytes),
    }
});

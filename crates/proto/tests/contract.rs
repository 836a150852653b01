//! The `.proto` files are the contract. These tests compile them afresh with protox and
//! check that the generated Rust code agrees: the descriptor it was built from is the same,
//! and messages it encodes decode field by field, by the names the `.proto` gives them.

use prost::Message;
use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value};
use rackfocus_proto::v1;
use std::path::Path;

fn fresh() -> prost_types::FileDescriptorSet {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    protox::compile([root.join("rackfocus/v1/farm.proto")], [&root]).expect("the protos compile")
}

#[test]
fn generated_code_was_built_from_the_proto_files_as_they_are() {
    let built = prost_types::FileDescriptorSet::decode(v1::FILE_DESCRIPTOR_SET).unwrap();
    assert!(
        built == fresh(),
        "proto/rackfocus/v1 changed since the code was generated: rebuild"
    );
}

fn pool() -> DescriptorPool {
    DescriptorPool::from_file_descriptor_set(fresh()).unwrap()
}

fn decode(name: &str, bytes: &[u8]) -> DynamicMessage {
    let d = pool()
        .get_message_by_name(name)
        .unwrap_or_else(|| panic!("{name} is in the proto"));
    DynamicMessage::decode(d, bytes).unwrap()
}

fn field(m: &DynamicMessage, name: &str) -> Value {
    assert!(
        m.descriptor().get_field_by_name(name).is_some(),
        "{} has no field {name}",
        m.descriptor().full_name()
    );
    m.get_field_by_name(name).unwrap().into_owned()
}

#[test]
fn unit_results_travel_as_the_proto_says() {
    let r = v1::UnitResult {
        worker_id: 7,
        job_id: 3,
        unit_id: 41,
        attempt: 2,
        frame: 5,
        tile: Some(v1::Rect {
            x0: 32,
            y0: 64,
            width: 16,
            height: 8,
        }),
        s0: 64,
        s1: 128,
        pixel_sums: vec![1, 2, 3].into(),
        aov_sums: vec![9].into(),
        invalid_samples: 11,
        rays: 12345,
        trace_seconds: 0.25,
        session_token: "1.7.ab".into(),
        run_id: 4,
        scene_hash: "cd".into(),
    };
    let m = decode("rackfocus.v1.UnitResult", &r.encode_to_vec());
    assert_eq!(field(&m, "worker_id"), Value::U64(7));
    assert_eq!(field(&m, "job_id"), Value::U64(3));
    assert_eq!(field(&m, "unit_id"), Value::U64(41));
    assert_eq!(field(&m, "attempt"), Value::U32(2));
    assert_eq!(field(&m, "frame"), Value::U32(5));
    assert_eq!(field(&m, "s0"), Value::U64(64));
    assert_eq!(field(&m, "s1"), Value::U64(128));
    assert_eq!(field(&m, "pixel_sums"), Value::Bytes(vec![1, 2, 3].into()));
    assert_eq!(field(&m, "aov_sums"), Value::Bytes(vec![9].into()));
    assert_eq!(field(&m, "invalid_samples"), Value::U64(11));
    assert_eq!(field(&m, "rays"), Value::U64(12345));
    assert_eq!(field(&m, "trace_seconds"), Value::F64(0.25));
    assert_eq!(field(&m, "session_token"), Value::String("1.7.ab".into()));
    assert_eq!(field(&m, "run_id"), Value::U64(4));
    assert_eq!(field(&m, "scene_hash"), Value::String("cd".into()));
    let Value::Message(tile) = field(&m, "tile") else {
        panic!("tile is a message")
    };
    assert_eq!(field(&tile, "x0"), Value::U32(32));
    assert_eq!(field(&tile, "height"), Value::U32(8));
}

#[test]
fn work_units_and_registration_travel_as_the_proto_says() {
    let u = v1::WorkUnit {
        job_id: 1,
        unit_id: 2,
        attempt: 3,
        frame: 4,
        tile: None,
        s0: 5,
        s1: 6,
        scene_hash: "ab".into(),
        overrides: Some(v1::Overrides {
            width: Some(640),
            height: None,
            spp: Some(0),
            seed: Some(9),
            ..Default::default()
        }),
        run_id: 8,
        pixel_mask: vec![0b101],
    };
    let m = decode("rackfocus.v1.WorkUnit", &u.encode_to_vec());
    assert_eq!(field(&m, "run_id"), Value::U64(8));
    assert_eq!(field(&m, "attempt"), Value::U32(3));
    assert_eq!(field(&m, "scene_hash"), Value::String("ab".into()));
    let Value::Message(o) = field(&m, "overrides") else {
        panic!("overrides is a message")
    };
    assert_eq!(field(&o, "width"), Value::U32(640));
    // proto3 `optional`: a present zero is told apart from an absent value.
    assert!(o.has_field_by_name("spp") && !o.has_field_by_name("height"));

    let r = v1::RegisterRequest {
        name: "n".into(),
        threads: 2,
        protocol_version: rackfocus_proto::PROTOCOL_VERSION,
        build_id: "b".into(),
        capacity: 4,
    };
    let m = decode("rackfocus.v1.RegisterRequest", &r.encode_to_vec());
    assert_eq!(field(&m, "protocol_version"), Value::U32(2));
    assert_eq!(field(&m, "build_id"), Value::String("b".into()));
    assert_eq!(field(&m, "capacity"), Value::U32(4));
}

#[test]
fn the_service_has_the_methods_the_code_serves() {
    let pool = pool();
    let s = pool.get_service_by_name("rackfocus.v1.RenderFarm").unwrap();
    let mut names: Vec<String> = s.methods().map(|m| m.name().to_string()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "Cancel",
            "FetchFrame",
            "FetchScene",
            "Heartbeat",
            "Leave",
            "Register",
            "Report",
            "ReportFailure",
            "Status",
            "Submit",
            "UploadScene",
            "Watch",
            "Work"
        ]
    );
    // The generated server routes exactly these paths.
    for n in &names {
        let path = format!("/rackfocus.v1.RenderFarm/{n}");
        assert!(
            GENERATED.contains(&format!("\"{path}\"")),
            "{path} is in the proto but not served"
        );
    }
}

/// The generated code itself.
const GENERATED: &str = include_str!(concat!(env!("OUT_DIR"), "/rackfocus.v1.rs"));

/// Every field of the protocol as it was first released (version 1), by message, name and
/// number: later versions add fields, never rename or renumber these.
const RELEASED_FIELDS: &[(&str, &str, u32)] = &[
    ("RegisterRequest", "name", 1),
    ("RegisterRequest", "threads", 2),
    ("RegisterRequest", "protocol_version", 3),
    ("RegisterRequest", "build_id", 4),
    ("RegisterRequest", "capacity", 5),
    ("RegisterResponse", "worker_id", 1),
    ("RegisterResponse", "heartbeat_interval_ms", 2),
    ("RegisterResponse", "lease_timeout_ms", 3),
    ("RegisterResponse", "reproducible", 4),
    ("WorkRequest", "worker_id", 1),
    ("Rect", "x0", 1),
    ("Rect", "y0", 2),
    ("Rect", "width", 3),
    ("Rect", "height", 4),
    ("Overrides", "width", 1),
    ("Overrides", "height", 2),
    ("Overrides", "spp", 3),
    ("Overrides", "seed", 4),
    ("Overrides", "frames", 5),
    ("Overrides", "focus_from", 6),
    ("Overrides", "focus_to", 7),
    ("Overrides", "ease", 8),
    ("Overrides", "noise_threshold", 9),
    ("Overrides", "min_spp", 10),
    ("Overrides", "spectral", 11),
    ("WorkUnit", "job_id", 1),
    ("WorkUnit", "unit_id", 2),
    ("WorkUnit", "attempt", 3),
    ("WorkUnit", "frame", 4),
    ("WorkUnit", "tile", 5),
    ("WorkUnit", "s0", 6),
    ("WorkUnit", "s1", 7),
    ("WorkUnit", "scene_hash", 8),
    ("WorkUnit", "overrides", 9),
    ("WorkUnit", "pixel_mask", 11),
    ("UnitResult", "worker_id", 1),
    ("UnitResult", "job_id", 2),
    ("UnitResult", "unit_id", 3),
    ("UnitResult", "attempt", 4),
    ("UnitResult", "frame", 5),
    ("UnitResult", "tile", 6),
    ("UnitResult", "s0", 7),
    ("UnitResult", "s1", 8),
    ("UnitResult", "pixel_sums", 9),
    ("UnitResult", "aov_sums", 10),
    ("UnitResult", "invalid_samples", 11),
    ("UnitResult", "rays", 12),
    ("UnitResult", "trace_seconds", 13),
    ("UnitFailure", "worker_id", 1),
    ("UnitFailure", "job_id", 2),
    ("UnitFailure", "unit_id", 3),
    ("UnitFailure", "attempt", 4),
    ("UnitFailure", "message", 5),
    ("ReportResponse", "outcome", 1),
    ("WorkerStats", "units_done", 1),
    ("WorkerStats", "samples", 2),
    ("WorkerStats", "rays", 3),
    ("WorkerStats", "scenes_fetched", 4),
    ("WorkerStats", "scenes_built", 5),
    ("WorkerStats", "trace_seconds", 6),
    ("HeartbeatRequest", "worker_id", 1),
    ("HeartbeatRequest", "stats", 2),
    ("LeaveRequest", "worker_id", 1),
    ("FetchSceneRequest", "scene_hash", 1),
    ("Chunk", "offset", 1),
    ("Chunk", "total", 2),
    ("Chunk", "data", 3),
    ("SceneBundle", "name", 1),
    ("SceneBundle", "format", 2),
    ("SceneBundle", "strict", 3),
    ("SceneBundle", "files", 4),
    ("SceneFile", "path", 1),
    ("SceneFile", "data", 2),
    ("UploadSceneResponse", "scene_hash", 1),
    ("SubmitRequest", "scene_hash", 1),
    ("SubmitRequest", "overrides", 2),
    ("SubmitRequest", "frames", 3),
    ("SubmitRequest", "tile", 4),
    ("SubmitRequest", "samples_per_unit", 5),
    ("SubmitRequest", "png", 6),
    ("SubmitRequest", "exposure", 7),
    ("SubmitRequest", "tonemap", 8),
    ("SubmitRequest", "exr_compression", 9),
    ("SubmitResponse", "job_id", 1),
    ("SubmitResponse", "units", 2),
    ("SubmitResponse", "frames", 3),
    ("SubmitResponse", "warnings", 4),
    ("WatchRequest", "job_id", 1),
    ("JobProgress", "job_id", 1),
    ("JobProgress", "state", 2),
    ("JobProgress", "units_done", 3),
    ("JobProgress", "units_total", 4),
    ("JobProgress", "samples_done", 5),
    ("JobProgress", "samples_total", 6),
    ("JobProgress", "samples_per_second", 7),
    ("JobProgress", "eta_seconds", 8),
    ("JobProgress", "workers", 9),
    ("JobProgress", "frames_done", 10),
    ("JobProgress", "frames_total", 11),
    ("JobProgress", "completed_frames", 12),
    ("JobProgress", "error", 13),
    ("JobProgress", "reproducible", 14),
    ("FetchFrameRequest", "job_id", 1),
    ("FetchFrameRequest", "frame", 2),
    ("FetchFrameRequest", "kind", 3),
    ("CancelRequest", "job_id", 1),
    ("WorkerInfo", "worker_id", 1),
    ("WorkerInfo", "name", 2),
    ("WorkerInfo", "threads", 3),
    ("WorkerInfo", "build_id", 4),
    ("WorkerInfo", "units_in_flight", 5),
    ("WorkerInfo", "stats", 6),
    ("WorkerInfo", "seconds_since_heartbeat", 7),
    ("JobInfo", "progress", 1),
    ("JobInfo", "scene", 2),
    ("JobInfo", "units_in_flight", 3),
    ("StatusResponse", "build_id", 1),
    ("StatusResponse", "protocol_version", 2),
    ("StatusResponse", "workers", 3),
    ("StatusResponse", "jobs", 4),
    ("StatusResponse", "units_in_flight", 5),
    ("StatusResponse", "results_accepted", 6),
    ("StatusResponse", "results_duplicate", 7),
    ("StatusResponse", "results_rejected", 8),
    ("StatusResponse", "determinism_violations", 9),
    ("StatusResponse", "leases_expired", 10),
];

#[test]
fn every_released_field_keeps_its_name_and_number() {
    let pool = pool();
    for (msg, name, number) in RELEASED_FIELDS {
        let d = pool
            .get_message_by_name(&format!("rackfocus.v1.{msg}"))
            .unwrap_or_else(|| panic!("message {msg} is gone"));
        let f = d
            .get_field_by_name(name)
            .unwrap_or_else(|| panic!("{msg}.{name} is gone"));
        assert_eq!(f.number(), *number, "{msg}.{name} was renumbered");
    }
    assert!(pool
        .get_service_by_name("rackfocus.v1.RenderFarm")
        .is_some());
}

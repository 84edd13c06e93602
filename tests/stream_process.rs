//! The streaming process without a window: the real worker with the bundled
//! model on the bundled scene, driven over its channels by a `StreamClient`
//! as the workbench drives it, and the two races a user hit in the GUI.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;
use std::time::Duration;

use ttt_model::MergePolicy;
use ttt_pipeline::streaming::StreamSettings;
use ttt_process::models::ModelChoice;
use ttt_process::{RefineRequest, RefineStart, StreamClient, StreamCommand, StreamMsg};

/// 12 frames; every 8th (0 and 8) held out, so 10 input views.
const INPUTS: usize = 10;

fn scene() -> PathBuf {
    ttt_process::bundled::scene_dir().expect("writing out the bundled scene")
}

/// The next message that still counts for `client` (stale ones are dropped, as the UI drops them).
fn next(client: &mut StreamClient<StreamMsg>, rx: &Receiver<StreamMsg>) -> StreamMsg {
    loop {
        let msg = rx.recv_timeout(Duration::from_secs(120)).expect("the worker answers within two minutes");
        if let Some(msg) = client.accept(msg) {
            return msg;
        }
    }
}

/// The next counting message that is not opening progress.
fn next_event(client: &mut StreamClient<StreamMsg>, rx: &Receiver<StreamMsg>) -> StreamMsg {
    loop {
        match next(client, rx) {
            StreamMsg::Progress { .. } => continue,
            other => return other,
        }
    }
}

#[test]
fn a_whole_stream_runs_over_the_channels() {
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    let settings = StreamSettings { chunk: 4, policy: MergePolicy::Regenerate, streaming: true, selective: None };
    let run = client.open(scene(), ModelChoice::Bundled, None, settings);
    // Progress first, tagged with the run.
    let mut saw_progress = false;
    let opened = loop {
        match next(&mut client, &rx) {
            StreamMsg::Progress { run: r, fraction, .. } => {
                assert_eq!(r, run);
                assert!((0.0..=1.0).contains(&fraction));
                saw_progress = true;
            }
            StreamMsg::Opened { run: r, scene } => {
                assert_eq!(r, run);
                break scene;
            }
            other => panic!("unexpected {other:?}"),
        }
    };
    assert!(saw_progress, "opening reports progress");
    assert_eq!(opened.prepared.inputs.len(), INPUTS);
    assert!(opened.summary.contains("bundled tttlrm-small"), "{}", opened.summary);
    let mut views = Vec::new();
    loop {
        assert!(client.send(StreamCommand::Step));
        match next_event(&mut client, &rx) {
            StreamMsg::Chunk { run: r, outcome } => {
                assert_eq!(r, run);
                assert!(!outcome.scene.is_empty() && outcome.stats.psnr.is_some() && outcome.renders.len() == 2);
                views.push(outcome.stats.views);
            }
            StreamMsg::Failed { run: r, error } => {
                assert_eq!(r, run);
                assert!(error.contains("every view is in already"), "{error}");
                break;
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(views, [4, 8, 10], "three chunks of at most 4 views");
    // Refine: progress, then a refined chunk with a higher held-out PSNR.
    let before = {
        let run = client.restart(StreamSettings { streaming: false, ..settings });
        assert!(matches!(next_event(&mut client, &rx), StreamMsg::Restarted { run: r } if r == run));
        client.send(StreamCommand::Step);
        match next_event(&mut client, &rx) {
            StreamMsg::Chunk { outcome, .. } => outcome.stats,
            other => panic!("unexpected {other:?}"),
        }
    };
    assert_eq!(before.views, INPUTS, "feed-forward pushes every view at once");
    // A procedural set has no sparse points: that start is refused, clearly, and the stream stays open.
    let request = |steps, start| RefineRequest {
        steps,
        max_size: 512,
        start,
        triplane: false,
        cancel: Arc::new(AtomicBool::new(false)),
    };
    client.send(StreamCommand::Refine(request(30, RefineStart::SparsePoints)));
    match next_event(&mut client, &rx) {
        StreamMsg::Failed { error, .. } => assert!(error.contains("no sparse points"), "{error}"),
        other => panic!("unexpected {other:?}"),
    }
    client.send(StreamCommand::Refine(request(30, RefineStart::Streamed)));
    let mut progress = 0;
    let mut snapshots = Vec::new();
    let mut start = None;
    let refined = loop {
        match next_event(&mut client, &rx) {
            StreamMsg::RefineProgress { progress: p, .. } => {
                assert_eq!(p.total, 30);
                if p.step == 0 {
                    start = p.psnr;
                }
                progress = p.step;
                if let Some(scene) = &p.scene {
                    assert!(!scene.is_empty() && p.psnr.is_some(), "a snapshot carries the scene and its scores");
                    snapshots.push(p.step);
                }
            }
            StreamMsg::Chunk { outcome, .. } => break outcome,
            other => panic!("unexpected {other:?}"),
        }
    };
    assert_eq!(progress, 30);
    assert_eq!(snapshots, [25, 30], "a snapshot every 25 steps and at the end");
    let done = refined.refined.expect("a refine's outcome says so");
    assert_eq!((done.steps, done.cancelled), (30, false));
    // Scored at the refine's size (the bundled scene's own 192x128), from step 0 on.
    assert_eq!(done.scored_at, ttt_scene::Resolution::new(192, 128));
    let (p0, p1) = (start.expect("the start is scored"), refined.stats.psnr.unwrap());
    assert!(p1 > p0, "refine raises the held-out PSNR: {p0:.2} -> {p1:.2} dB");
    assert!(before.psnr.is_some(), "the stream scored its chunk at the model's size");
}

/// Toggling Streaming/Feed-forward while the set is still being prepared
/// restarts the run before it opened: the open must still count, and the
/// restart must be answered, or the window waits on "Loading..." forever.
#[test]
fn a_restart_while_the_set_is_prepared_is_answered() {
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    let first = client.open(scene(), ModelChoice::Bundled, None, StreamSettings::default());
    let restarted = client.restart(StreamSettings { streaming: false, ..Default::default() });
    assert!(restarted > first);
    match next_event(&mut client, &rx) {
        StreamMsg::Opened { run, .. } => {
            assert_eq!(run, first, "the open carries the worker's first run and still counts")
        }
        other => panic!("expected the open, got {other:?}"),
    }
    match next_event(&mut client, &rx) {
        StreamMsg::Restarted { run } => assert_eq!(run, restarted),
        other => panic!("expected the restart's answer, got {other:?}"),
    }
    client.send(StreamCommand::Step);
    match next_event(&mut client, &rx) {
        StreamMsg::Chunk { run, outcome } => {
            assert_eq!(run, restarted);
            assert_eq!(outcome.stats.views, INPUTS, "the restart's feed-forward settings apply");
        }
        other => panic!("unexpected {other:?}"),
    }
}

/// A set that fails to open, superseded by one that opens: the stale failure
/// must not count (the window showed it, and kept it, while the new set opened).
#[test]
fn a_superseded_failure_does_not_count() {
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    let missing = std::env::temp_dir().join(format!("ttt-no-such-set-{}", std::process::id()));
    let stale = client.open(missing, ModelChoice::Bundled, None, StreamSettings::default());
    // Let the failure arrive before the second open, so the test sees it dropped.
    let failure = loop {
        let msg = rx.recv_timeout(Duration::from_secs(60)).expect("the failure arrives");
        if matches!(msg, StreamMsg::OpenFailed { .. }) {
            break msg;
        }
    };
    assert_eq!(failure.run(), stale);
    let good = client.open(scene(), ModelChoice::Bundled, None, StreamSettings::default());
    assert!(!client.is_current(&failure), "a failure of the superseded worker no longer counts");
    assert!(client.accept(failure).is_none());
    match next_event(&mut client, &rx) {
        StreamMsg::Opened { run, .. } => assert_eq!(run, good),
        other => panic!("expected the new set to open, got {other:?}"),
    }
    // And a failure of the current worker does count.
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    client.open(
        std::env::temp_dir().join("ttt-no-such-set-either"),
        ModelChoice::Bundled,
        None,
        StreamSettings::default(),
    );
    match next_event(&mut client, &rx) {
        StreamMsg::OpenFailed { error, .. } => assert!(error.contains("no such file or folder"), "{error}"),
        other => panic!("unexpected {other:?}"),
    }
    assert!(!client.has_worker(), "a failed open ends the worker");
}

/// Messages from before a close, or from the previous run, are dropped.
#[test]
fn replies_of_other_runs_are_dropped() {
    let (tx, _rx) = channel::<StreamMsg>();
    let mut client = StreamClient::new(tx);
    let run = client.open(scene(), ModelChoice::Bundled, None, StreamSettings::default());
    let failed = |run| StreamMsg::Failed { run, error: String::new() };
    assert!(client.is_current(&failed(run)));
    let next_run = client.restart(StreamSettings::default());
    assert!(!client.is_current(&failed(run)), "the previous run's failure");
    assert!(client.is_current(&failed(next_run)));
    assert!(
        client.is_current(&StreamMsg::Progress { run, stage: "x", fraction: 0.5 }),
        "opening progress of the current worker"
    );
    client.close();
    assert!(!client.is_current(&failed(next_run)), "nothing counts after a close");
}

/// The triplane decoder over the channels: a model without it says so; the bundled triplane
/// model's field is read from the same stream after each chunk, placed in the dataset's world,
/// and scored on the held-out views.
#[test]
fn the_worker_reads_the_triplane_field_of_the_stream() {
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    let settings = StreamSettings { chunk: 5, policy: MergePolicy::Regenerate, streaming: true, selective: None };
    client.open(scene(), ModelChoice::Bundled, None, settings);
    match next_event(&mut client, &rx) {
        StreamMsg::Opened { scene, .. } => assert!(!scene.has_triplane),
        other => panic!("unexpected {other:?}"),
    }
    client.send(StreamCommand::Step);
    assert!(matches!(next_event(&mut client, &rx), StreamMsg::Chunk { .. }));
    client.send(StreamCommand::Triplane);
    match next_event(&mut client, &rx) {
        StreamMsg::Failed { error, .. } => assert!(error.contains("no triplane decoder"), "{error}"),
        other => panic!("unexpected {other:?}"),
    }
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    client.open(scene(), ModelChoice::BundledTriplane, None, settings);
    match next_event(&mut client, &rx) {
        StreamMsg::Opened { scene, .. } => assert!(scene.has_triplane),
        other => panic!("unexpected {other:?}"),
    }
    let mut fields = Vec::new();
    for _ in 0..2 {
        client.send(StreamCommand::Step);
        assert!(matches!(next_event(&mut client, &rx), StreamMsg::Chunk { .. }));
        client.send(StreamCommand::Triplane);
        match next_event(&mut client, &rx) {
            StreamMsg::Triplane { outcome, .. } => {
                assert_eq!(outcome.renders.len(), 2);
                assert!(outcome.psnr.is_some_and(|p| p.is_finite() && p > 5.0), "{:?}", outcome.psnr);
                fields.push((outcome.views, outcome.field));
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!((fields[0].0, fields[1].0), (5, 10));
    assert_ne!(fields[0].1.field.planes, fields[1].1.field.planes, "the second chunk changes the field");
    assert!(fields[1].1.scale > 0.0);
}

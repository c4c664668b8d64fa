//! The `file` frame source and its writer: round trips, deterministic replay, timing, and a
//! typed error (never a panic) for every kind of damaged sequence.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vservo_camera::{
    AtEnd, CameraError, FileSequenceError, FileSequenceWriter, FileSource, FileSourceConfig,
    FrameSource, INDEX_FILE, PixelFormat, ReplayRate,
};
use vservo_test_support::ScratchDir;

const WIDTH: u32 = 64;
const HEIGHT: u32 = 48;
/// Source rows are padded, as a V4L2 buffer's may be; the files hold packed rows.
const STRIDE: u32 = 70;

fn pixel(sequence: u64, x: u32, y: u32) -> u8 {
    (u64::from(x) * 3 + u64::from(y) * 5 + sequence * 11) as u8
}

fn padded_frame(sequence: u64) -> Vec<u8> {
    let mut luma = vec![0xEE; (STRIDE * HEIGHT) as usize];
    for y in 0..HEIGHT {
        for x in 0..WIDTH {
            luma[(y * STRIDE + x) as usize] = pixel(sequence, x, y);
        }
    }
    luma
}

/// Frames at these (sequence, capture ms); note the gap after 2 (a dropped frame).
const RECORDED: [(u64, u64); 5] = [(0, 1000), (1, 1010), (2, 1020), (4, 1040), (5, 1050)];

fn write_sequence(directory: &Path) {
    let mut writer = FileSequenceWriter::create(directory).unwrap();
    for (sequence, ms) in RECORDED {
        writer
            .write(
                sequence,
                Duration::from_millis(ms),
                WIDTH,
                HEIGHT,
                STRIDE,
                &padded_frame(sequence),
            )
            .unwrap();
    }
    assert_eq!(writer.finish().unwrap(), RECORDED.len());
}

fn open(directory: &Path, rate: ReplayRate, at_end: AtEnd) -> Result<FileSource, CameraError> {
    FileSource::open(FileSourceConfig {
        directory: directory.to_owned(),
        rate,
        at_end,
    })
}

const PATIENCE: Duration = Duration::from_secs(10);

#[test]
fn round_trip_keeps_pixels_sequence_numbers_and_recorded_timing() {
    let scratch = ScratchDir::new("camera", "round-trip");
    write_sequence(scratch.path());
    let mut source = open(scratch.path(), ReplayRate::Recorded, AtEnd::Stop).unwrap();
    let format = source.format();
    assert_eq!(
        (format.width, format.height, format.stride),
        (WIDTH, HEIGHT, WIDTH)
    );
    assert_eq!(format.pixel_format, PixelFormat::Grey);
    // 50 ms over 5 sequence steps: 10 ms per frame.
    assert_eq!(format.frame_interval, (1, 100));

    let started = Instant::now();
    let mut first_time = None;
    for (sequence, ms) in RECORDED {
        let frame = source.next_frame(PATIENCE).unwrap();
        assert_eq!(u64::from(frame.sequence), sequence);
        for y in 0..HEIGHT {
            let expected: Vec<u8> = (0..WIDTH).map(|x| pixel(sequence, x, y)).collect();
            assert_eq!(
                frame.row(y),
                expected.as_slice(),
                "frame {sequence} row {y}"
            );
        }
        // Replayed capture times keep the recorded intervals exactly.
        let first = *first_time.get_or_insert(frame.timestamp);
        assert_eq!(frame.timestamp - first, Duration::from_millis(ms - 1000));
    }
    // The replay took the recorded 40 ms, not less.
    assert!(started.elapsed() >= Duration::from_millis(40));
    let end = source.next_frame(PATIENCE).unwrap_err();
    assert!(
        matches!(&end, CameraError::EndOfSequence { frames: 5, .. }),
        "{end:?}"
    );
}

#[test]
fn replay_is_deterministic_and_a_given_rate_sets_the_timing() {
    let scratch = ScratchDir::new("camera", "deterministic");
    write_sequence(scratch.path());
    let replay = || {
        let mut source = open(
            scratch.path(),
            ReplayRate::FramesPerSecond(500),
            AtEnd::Stop,
        )
        .unwrap();
        assert_eq!(source.format().frame_interval, (1, 500));
        let mut frames = Vec::new();
        let mut first = None;
        while let Ok(frame) = source.next_frame(PATIENCE) {
            let start = *first.get_or_insert(frame.timestamp);
            frames.push((frame.sequence, frame.timestamp - start, frame.luma.to_vec()));
        }
        frames
    };
    let (a, b) = (replay(), replay());
    assert_eq!(a, b);
    let offsets: Vec<_> = a.iter().map(|(_, offset, _)| *offset).collect();
    let expected: Vec<_> = (0..5).map(|i| Duration::from_millis(2 * i)).collect();
    assert_eq!(offsets, expected);
}

#[test]
fn looping_continues_the_sequence_numbers() {
    let scratch = ScratchDir::new("camera", "loop");
    write_sequence(scratch.path());
    let mut source = open(
        scratch.path(),
        ReplayRate::FramesPerSecond(1000),
        AtEnd::Loop,
    )
    .unwrap();
    let sequences: Vec<u32> = (0..7)
        .map(|_| source.next_frame(PATIENCE).unwrap().sequence)
        .collect();
    assert_eq!(sequences, [0, 1, 2, 4, 5, 6, 7]);
}

#[test]
fn a_frame_not_due_within_the_timeout_is_a_timeout_and_comes_later() {
    let scratch = ScratchDir::new("camera", "timeout");
    write_sequence(scratch.path());
    let mut source = open(scratch.path(), ReplayRate::FramesPerSecond(4), AtEnd::Stop).unwrap();
    assert_eq!(source.next_frame(PATIENCE).unwrap().sequence, 0);
    let error = source.next_frame(Duration::from_millis(20)).unwrap_err();
    assert!(matches!(error, CameraError::Timeout(_)), "{error:?}");
    assert_eq!(source.next_frame(PATIENCE).unwrap().sequence, 1);
}

fn frame_file(directory: &Path, sequence: u64) -> PathBuf {
    directory.join(format!("frame-{sequence:08}.pgm"))
}

/// Replays until the first error.
fn first_error(directory: &Path) -> CameraError {
    let mut source = match open(directory, ReplayRate::FramesPerSecond(1000), AtEnd::Stop) {
        Ok(source) => source,
        Err(error) => return error,
    };
    loop {
        if let Err(error) = source.next_frame(PATIENCE) {
            return error;
        }
    }
}

#[test]
fn a_truncated_frame_is_reported_with_its_file_and_frame() {
    let scratch = ScratchDir::new("camera", "truncated");
    write_sequence(scratch.path());
    let victim = frame_file(scratch.path(), 2);
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() - 100]).unwrap();
    let error = first_error(scratch.path());
    match &error {
        CameraError::File(FileSequenceError::Truncated {
            path,
            sequence: 2,
            bytes,
            expected,
        }) => {
            assert_eq!(path, &victim);
            assert_eq!(*expected, (WIDTH * HEIGHT) as usize);
            assert_eq!(*bytes, expected - 100);
        }
        other => panic!("{other:?}"),
    }
    assert!(error.to_string().contains("frame-00000002.pgm"), "{error}");
    assert!(error.to_string().contains("frame 2"), "{error}");
}

#[test]
fn a_corrupt_header_is_not_a_pgm() {
    let scratch = ScratchDir::new("camera", "corrupt");
    write_sequence(scratch.path());
    let victim = frame_file(scratch.path(), 4);
    std::fs::write(&victim, b"P6\n64 48\n255\n").unwrap();
    let error = first_error(scratch.path());
    assert!(
        matches!(&error, CameraError::File(FileSequenceError::NotPgm { path, sequence: 4, .. }) if path == &victim),
        "{error:?}"
    );
    std::fs::write(&victim, b"P5\n64 x\n255\n").unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::NotPgm { sequence: 4, .. })
    ));
    std::fs::write(&victim, b"P5\n64 48\n65535\n").unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::NotPgm { sequence: 4, .. })
    ));
    std::fs::write(&victim, b"").unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::NotPgm { sequence: 4, .. })
    ));
}

#[test]
fn a_frame_of_the_wrong_size_or_with_extra_bytes_is_reported() {
    let scratch = ScratchDir::new("camera", "wrong-size");
    write_sequence(scratch.path());
    let victim = frame_file(scratch.path(), 1);
    let mut small = b"P5\n# a comment\n32 48\n255\n".to_vec();
    small.extend(std::iter::repeat_n(7u8, 32 * 48));
    std::fs::write(&victim, &small).unwrap();
    let error = first_error(scratch.path());
    assert!(
        matches!(
            &error,
            CameraError::File(FileSequenceError::WrongSize {
                path,
                sequence: 1,
                width: 32,
                height: 48,
                expected_width: WIDTH,
                expected_height: HEIGHT,
            }) if path == &victim
        ),
        "{error:?}"
    );

    let mut long = std::fs::read(frame_file(scratch.path(), 0)).unwrap();
    long.extend_from_slice(&[1, 2, 3]);
    std::fs::write(&victim, &long).unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::TrailingBytes {
            sequence: 1,
            extra: 3,
            ..
        })
    ));
}

#[test]
fn a_missing_frame_file_names_the_file() {
    let scratch = ScratchDir::new("camera", "missing");
    write_sequence(scratch.path());
    let victim = frame_file(scratch.path(), 5);
    std::fs::remove_file(&victim).unwrap();
    let error = first_error(scratch.path());
    assert!(
        matches!(&error, CameraError::File(FileSequenceError::Io { path, .. }) if path == &victim),
        "{error:?}"
    );
}

#[test]
fn damaged_indexes_are_reported_by_line() {
    let scratch = ScratchDir::new("camera", "index");
    write_sequence(scratch.path());
    let index = scratch.join(INDEX_FILE);
    let cases: [(&str, usize); 5] = [
        ("seq,time,file\n0,1,frame-00000000.pgm\n", 1),
        ("sequence,capture_time_ns,file\n0,1\n", 2),
        (
            "sequence,capture_time_ns,file\n# comment\nx,1,frame-00000000.pgm\n",
            3,
        ),
        (
            "sequence,capture_time_ns,file\n0,-5,frame-00000000.pgm\n",
            2,
        ),
        ("sequence,capture_time_ns,file\n0,5, \n", 2),
    ];
    for (text, bad_line) in cases {
        std::fs::write(&index, text).unwrap();
        let error = first_error(scratch.path());
        assert!(
            matches!(&error, CameraError::File(FileSequenceError::BadIndexLine { path, line, .. })
                if path == &index && *line == bad_line),
            "{text:?}: {error:?}"
        );
    }
    std::fs::write(&index, "sequence,capture_time_ns,file\n").unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::EmptySequence { .. })
    ));
    std::fs::write(
        &index,
        "sequence,capture_time_ns,file\n1,5,frame-00000001.pgm\n0,6,frame-00000000.pgm\n",
    )
    .unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::SequenceNotIncreasing {
            sequence: 0,
            previous: 1
        })
    ));
    std::fs::remove_file(&index).unwrap();
    assert!(matches!(
        first_error(scratch.path()),
        CameraError::File(FileSequenceError::Io { path, .. }) if path == index
    ));
}

#[test]
fn the_writer_refuses_inconsistent_frames() {
    let scratch = ScratchDir::new("camera", "writer");
    let mut writer = FileSequenceWriter::create(scratch.path()).unwrap();
    let frame = padded_frame(0);
    writer
        .write(3, Duration::from_millis(5), WIDTH, HEIGHT, STRIDE, &frame)
        .unwrap();
    assert!(matches!(
        writer.write(3, Duration::from_millis(6), WIDTH, HEIGHT, STRIDE, &frame),
        Err(FileSequenceError::SequenceNotIncreasing {
            sequence: 3,
            previous: 3
        })
    ));
    assert!(matches!(
        writer.write(4, Duration::from_millis(4), WIDTH, HEIGHT, STRIDE, &frame),
        Err(FileSequenceError::TimeNotIncreasing { sequence: 4 })
    ));
    assert!(matches!(
        writer.write(
            4,
            Duration::from_millis(6),
            WIDTH / 2,
            HEIGHT,
            STRIDE,
            &frame
        ),
        Err(FileSequenceError::WrongSize { .. })
    ));
    assert!(matches!(
        writer.write(
            4,
            Duration::from_millis(6),
            WIDTH,
            HEIGHT,
            STRIDE,
            &frame[..100]
        ),
        Err(FileSequenceError::ShortBuffer { .. })
    ));
    assert_eq!(writer.finish().unwrap(), 1);
    // A standard P5 header: what any PGM reader expects.
    let bytes = std::fs::read(frame_file(scratch.path(), 3)).unwrap();
    assert!(bytes.starts_with(b"P5\n64 48\n255\n"));
    assert_eq!(
        bytes.len(),
        "P5\n64 48\n255\n".len() + (WIDTH * HEIGHT) as usize
    );
}

#[test]
fn next_frame_into_writes_the_frame_into_the_callers_buffer() {
    let scratch = ScratchDir::new("camera", "into");
    write_sequence(scratch.path());
    let mut source = open(
        scratch.path(),
        ReplayRate::FramesPerSecond(1000),
        AtEnd::Stop,
    )
    .unwrap();
    let mut destination = vec![std::mem::MaybeUninit::<u8>::uninit(); (WIDTH * HEIGHT) as usize];
    let start = destination.as_ptr() as usize;
    let (info, written) = source.next_frame_into(PATIENCE, &mut destination).unwrap();
    assert_eq!(
        (info.width, info.height, info.stride, info.sequence),
        (WIDTH, HEIGHT, WIDTH, 0)
    );
    assert_eq!(written.as_ptr() as usize, start);
    assert_eq!(written.len(), info.bytes());
    assert_eq!(written[(WIDTH + 2) as usize], pixel(0, 2, 1));

    let mut small = vec![std::mem::MaybeUninit::<u8>::uninit(); 10];
    let error = source.next_frame_into(PATIENCE, &mut small).unwrap_err();
    assert!(
        matches!(error, CameraError::DestinationTooSmall { bytes: 10, needed } if needed == (WIDTH * HEIGHT) as usize),
        "{error:?}"
    );
}

#[test]
fn looping_a_sequence_without_a_recorded_rate_needs_a_given_rate() {
    let scratch = ScratchDir::new("camera", "no-rate");
    let mut writer = FileSequenceWriter::create(scratch.path()).unwrap();
    writer
        .write(
            0,
            Duration::from_millis(7),
            WIDTH,
            HEIGHT,
            STRIDE,
            &padded_frame(0),
        )
        .unwrap();
    writer.finish().unwrap();
    let error = open(scratch.path(), ReplayRate::Recorded, AtEnd::Loop).unwrap_err();
    assert!(
        matches!(
            error,
            CameraError::File(FileSequenceError::NoRecordedRate { .. })
        ),
        "{error:?}"
    );
    let mut source = open(
        scratch.path(),
        ReplayRate::FramesPerSecond(1000),
        AtEnd::Loop,
    )
    .unwrap();
    assert_eq!(source.next_frame(PATIENCE).unwrap().sequence, 0);
    assert_eq!(source.next_frame(PATIENCE).unwrap().sequence, 1);
}

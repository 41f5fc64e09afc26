//! The real rig's camera sources.

use std::process::Command;
use uvs_rigs::rtx::{CameraSource, ImageSequence, RawPipe};

#[test]
fn image_sequence_pairs_pngs_in_name_order() {
    let dir = std::env::temp_dir().join(format!("uvs-rtx-seq-{}", std::process::id()));
    let (left, right) = (dir.join("left"), dir.join("right"));
    for d in [&left, &right] {
        std::fs::create_dir_all(d).expect("dir");
    }
    // Written out of order: the source must sort by name.
    for (name, grey) in [("b.png", 20u8), ("a.png", 10), ("c.png", 30)] {
        for (d, offset) in [(&left, 0u8), (&right, 1)] {
            image::GrayImage::from_pixel(5, 4, image::Luma([grey + offset]))
                .save(d.join(name))
                .expect("png");
        }
    }
    std::fs::write(left.join("notes.txt"), "not an image").expect("txt");
    let mut seq = ImageSequence::open(&left, &right).expect("sequence");
    assert_eq!(seq.len(), 3);
    let greys: Vec<[u8; 2]> = (0..3)
        .map(|_| {
            let f = seq.capture().expect("frame");
            [f.left.get_pixel(0, 0).0[0], f.right.get_pixel(4, 3).0[0]]
        })
        .collect();
    assert_eq!(greys, [[10, 11], [20, 21], [30, 31]]);
    assert!(seq.capture().is_err(), "past the end without repeat");
    let mut again = ImageSequence::open(&left, &right)
        .expect("sequence")
        .repeat(true);
    for _ in 0..4 {
        again.capture().expect("repeats");
    }
    std::fs::remove_file(right.join("c.png")).expect("rm");
    assert!(
        ImageSequence::open(&left, &right).is_err(),
        "unequal counts"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn raw_pipe_reads_frames_from_child_processes() {
    // `head` is everywhere: 2 frames of 6x4 bytes each side.
    let child = |byte: &str| {
        let mut c = Command::new("sh");
        c.arg("-c")
            .arg(format!("yes {byte} | tr -d '\\n' | head -c 48"));
        c
    };
    let mut pipe = RawPipe::spawn(child("A"), child("B"), 6, 4).expect("spawn");
    for _ in 0..2 {
        let f = pipe.capture().expect("frame");
        assert_eq!(f.left.dimensions(), (6, 4));
        assert_eq!(f.left.get_pixel(5, 3).0, [b'A']);
        assert_eq!(f.right.get_pixel(0, 0).0, [b'B']);
    }
    assert!(pipe.capture().is_err(), "the children's output is used up");
}

#[test]
fn raw_pipe_reads_ffmpeg_test_frames() {
    let have_ffmpeg = Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_ffmpeg {
        // CI installs ffmpeg and sets this, so there the test cannot skip.
        assert!(
            std::env::var_os("UVS_REQUIRE_FFMPEG").is_none(),
            "UVS_REQUIRE_FFMPEG is set but ffmpeg is not on PATH"
        );
        println!("note: ffmpeg is not on PATH; skipping the ffmpeg pipe test");
        return;
    }
    let ffmpeg = || {
        let mut c = Command::new("ffmpeg");
        c.args([
            "-loglevel",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=64x48:rate=10",
            "-frames:v",
            "3",
            "-pix_fmt",
            "gray",
            "-f",
            "rawvideo",
            "-",
        ]);
        c
    };
    let mut pipe = RawPipe::spawn(ffmpeg(), ffmpeg(), 64, 48).expect("ffmpeg");
    for _ in 0..3 {
        let f = pipe.capture().expect("frame");
        assert_eq!(f.left.dimensions(), (64, 48));
        // testsrc is colourful: the frame is not flat.
        let (lo, hi) = f
            .left
            .pixels()
            .fold((255, 0), |(lo, hi), p| (lo.min(p.0[0]), hi.max(p.0[0])));
        assert!(hi > lo + 50, "flat frame {lo}..{hi}");
    }
}

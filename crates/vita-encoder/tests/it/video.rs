//! Video decoding through ffmpeg (the static one that `scripts/bootstrap.sh --export` installs
//! with imageio-ffmpeg, unless VITA_FFMPEG names another).

use vita_tests as common;

use vita_encoder::decode_video;

/// The default frame limit.
const MAX: u64 = vita_encoder::DEFAULT_MAX_PIXELS;

#[test]
fn decodes_with_stride_and_limit_and_reports_bad_files() {
    let ffmpeg = common::ffmpeg();
    // decode_video reads VITA_FFMPEG; every test of this binary sets the same value.
    std::env::set_var("VITA_FFMPEG", &ffmpeg);
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("clip.mp4");
    common::make_video(&ffmpeg, &video, 12);

    let mut sizes = Vec::new();
    let n = decode_video(&video, 1, None, MAX, |f| {
        sizes.push(f.dimensions());
        Ok(())
    })
    .unwrap();
    assert_eq!(n, 12);
    assert!(sizes.iter().all(|&s| s == (160, 120)));
    assert_eq!(decode_video(&video, 5, None, MAX, |_| Ok(())).unwrap(), 3); // frames 0, 5, 10
    assert_eq!(
        decode_video(&video, 2, Some(4), MAX, |_| Ok(())).unwrap(),
        4
    );
    // Frames over the limit stop the decoding at the first frame's header, naming the file.
    let err = decode_video(&video, 1, None, 160 * 120 - 1, |_| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("clip.mp4") && err.contains("160 × 120") && err.contains("`max_pixels`"),
        "{err}"
    );

    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"definitely not a video").unwrap();
    let err = decode_video(&junk, 1, None, MAX, |_| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("junk.mp4") && err.contains("ffmpeg cannot decode"),
        "{err}"
    );

    std::env::set_var("VITA_FFMPEG", dir.path().join("no-ffmpeg-here"));
    let err = decode_video(&video, 1, None, MAX, |_| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("install ffmpeg"), "{err}");
    std::env::set_var("VITA_FFMPEG", &ffmpeg);
}

//! `vita serve` against a live server on loopback: values equal `vita score`'s bit for bit
//! (one episode or many, frame by frame or batched, images or embeddings), bad input is
//! refused without touching other episodes, and floods, disconnects and idle episodes leave
//! it up and its memory bounded. A small load test reports throughput and latency.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use vita_tests::{ok, s, vita, vita_exe};

use crate::eval::{shared, shared_checkpoint};

/// A `vita serve` child process, killed on drop.
struct Served {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `vita serve ARGS --addr 127.0.0.1:0` and waits for its "listening" line.
fn serve(args: &[&str]) -> Served {
    let mut child = Command::new(vita_exe())
        .arg("serve")
        .args(args)
        .args(["--addr", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start vita serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    Served { child, addr }
}

/// `vita serve` of the shared VITA checkpoint with the tiny encoder and `extra` flags; also
/// the checkpoint's folder.
fn serve_vita(extra: &[&str]) -> (Served, PathBuf) {
    let ckpt = shared_checkpoint("vita");
    let mut args = vec!["--checkpoint", s(&ckpt), "--encoder", s(&shared().encoder)];
    args.extend(extra);
    (serve(&args), ckpt)
}

/// One HTTP/1.1 request; returns the status and the body (JSON when it parses).
fn http(addr: SocketAddr, method: &str, path: &str, kind: &str, body: &[u8]) -> (u16, Value) {
    http_with(addr, method, path, kind, body, None)
}

fn http_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    kind: &str,
    body: &[u8],
    token: Option<&str>,
) -> (u16, Value) {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: {kind}\r\n{auth}\
         Content-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(body).unwrap();
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw);
    let status = text[9..12].parse().unwrap();
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    let value = serde_json::from_str(body).unwrap_or_else(|_| Value::String(body.to_string()));
    (status, value)
}

fn post(addr: SocketAddr, path: &str, body: &Value) -> (u16, Value) {
    http(
        addr,
        "POST",
        path,
        "application/json",
        body.to_string().as_bytes(),
    )
}

/// Opens an episode with the given text embedding; returns its id.
fn open(addr: SocketAddr, task: &str, text: &[f32]) -> u64 {
    let (status, body) = post(
        addr,
        "/v1/episodes",
        &json!({"task": task, "text_embedding": text}),
    );
    assert_eq!(status, 201, "{body}");
    body["id"].as_u64().unwrap()
}

fn value(body: &Value) -> f64 {
    body["value"]
        .as_f64()
        .unwrap_or_else(|| panic!("no value in {body}"))
}

/// `vita score --store --id` values of `id` with the method of `method` (flags).
fn scored_by(method: &[&str], store: &Path, id: &str) -> Vec<f64> {
    let mut args = vec!["score"];
    args.extend(method);
    args.extend(["--store", s(store), "--id", id, "--format", "json"]);
    let report: Value = serde_json::from_slice(&ok(vita(&args)).stdout).unwrap();
    report["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

/// `vita score --store --id` values of `id` with the checkpoint `ckpt`.
fn scored(ckpt: &Path, store: &Path, id: &str) -> Vec<f64> {
    scored_by(&["--checkpoint", s(ckpt)], store, id)
}

/// The first `n` trajectories of the shared store: id, image rows, text.
fn trajectories(n: usize) -> Vec<(String, Vec<Vec<f32>>, Vec<f32>)> {
    let store = vita::Store::open(&shared().store).unwrap();
    store.entries()[..n]
        .iter()
        .map(|e| {
            let f = store.features(e).unwrap();
            let rows = f.image_embeds.chunks(f.dim).map(<[f32]>::to_vec).collect();
            (e.id.clone(), rows, f.text_embeds)
        })
        .collect()
}

#[test]
#[allow(clippy::needless_range_loop)] // t is the frame index of three episodes at once
fn served_values_equal_vita_score_bit_for_bit_alone_interleaved_and_batched() {
    let sh = shared();
    let ckpts: Vec<PathBuf> = ["vita", "clip-gru", "clip-ft"]
        .into_iter()
        .map(shared_checkpoint)
        .collect();
    let mut methods: Vec<Vec<&str>> = ckpts
        .iter()
        .map(|dir| vec!["--checkpoint", s(dir)])
        .collect();
    methods.push(vec!["--method", "vlm-cl"]);
    methods.push(vec!["--method", "vlm-rm"]);
    for method in &methods {
        let mut args = method.clone();
        args.extend(["--encoder", s(&sh.encoder)]);
        let served = serve(&args);
        let addr = served.addr;
        let trajs = trajectories(3);
        let want: Vec<Vec<f64>> = trajs
            .iter()
            .map(|(id, _, _)| scored_by(&args, &sh.store, id))
            .collect();
        // One frame per request, the three episodes interleaved.
        let ids: Vec<u64> = trajs
            .iter()
            .map(|(id, _, text)| open(addr, id, text))
            .collect();
        let longest = trajs.iter().map(|t| t.1.len()).max().unwrap();
        for t in 0..longest {
            for (e, (_, rows, _)) in trajs.iter().enumerate() {
                let Some(row) = rows.get(t) else { continue };
                let path = format!("/v1/episodes/{}/frames", ids[e]);
                let (status, body) = post(addr, &path, &json!({"embedding": row}));
                assert_eq!(status, 200, "{body}");
                assert_eq!(body["t"], t);
                assert_eq!(
                    value(&body).to_bits(),
                    want[e][t].to_bits(),
                    "{method:?} {e} {t}"
                );
            }
        }
        // Reset, then every episode's frame t in one batch request.
        for id in &ids {
            let (status, body) = post(addr, &format!("/v1/episodes/{id}/reset"), &json!({}));
            assert_eq!((status, body["frames"].as_u64()), (200, Some(0)), "{body}");
        }
        for t in 0..longest {
            let frames: Vec<Value> = trajs
                .iter()
                .zip(&ids)
                .filter_map(|((_, rows, _), id)| {
                    rows.get(t).map(|r| json!({"episode": id, "embedding": r}))
                })
                .collect();
            let (status, body) = post(addr, "/v1/frames:batch", &json!({ "frames": frames }));
            assert_eq!(status, 200, "{body}");
            for r in body["results"].as_array().unwrap() {
                let e = ids.iter().position(|id| r["episode"] == *id).unwrap();
                assert_eq!(
                    value(r).to_bits(),
                    want[e][t].to_bits(),
                    "{method:?} batch {e} {t}"
                );
            }
        }
    }
}

/// The frames of the shared world's first training trajectory, copied under sortable names.
fn frames_folder(dir: &Path) -> (PathBuf, Vec<Vec<u8>>) {
    let images = shared()
        .dir
        .join("world/synth_train/raw/traj_group0/traj0/images0");
    let n = std::fs::read_dir(&images).unwrap().count();
    let out = dir.join("frames");
    std::fs::create_dir_all(&out).unwrap();
    let bytes: Vec<Vec<u8>> = (0..n)
        .map(|t| std::fs::read(images.join(format!("im_{t}.jpg"))).unwrap())
        .collect();
    for (t, b) in bytes.iter().enumerate() {
        std::fs::write(out.join(format!("f{t:03}.jpg")), b).unwrap();
    }
    (out, bytes)
}

#[test]
fn served_images_are_encoded_as_vita_score_encodes_them() {
    let sh = shared();
    let dir = tempfile::tempdir().unwrap();
    let (folder, images) = frames_folder(dir.path());
    let ckpt = shared_checkpoint("vita");
    let task = "put the block in the bowl";
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--frames",
        s(&folder),
        "--task",
        task,
        "--encoder",
        s(&sh.encoder),
        "--format",
        "json",
    ]));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    let want: Vec<f64> = report["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(want.len(), images.len());
    // One at a time (a batch of one image), and again as base64 in one batch request
    // with another episode's frames (a batch of many): libtorch's encoder rounds a frame's
    // embedding by the batch it is in, in the last bits only.
    let (served, _) = serve_vita(&[]);
    let addr = served.addr;
    let (status, body) = post(addr, "/v1/episodes", &json!({ "task": task }));
    assert_eq!(status, 201, "{body}");
    let id = body["id"].as_u64().unwrap();
    let mut alone = Vec::new();
    for (t, image) in images.iter().enumerate() {
        let (status, body) = http(
            addr,
            "POST",
            &format!("/v1/episodes/{id}/frames"),
            "image/jpeg",
            image,
        );
        assert_eq!(
            (status, body["t"].as_u64()),
            (200, Some(t as u64)),
            "{body}"
        );
        alone.push(value(&body));
    }
    let (_, other) = post(addr, "/v1/episodes", &json!({ "task": task }));
    let other = other["id"].as_u64().unwrap();
    post(addr, &format!("/v1/episodes/{id}/reset"), &json!({}));
    use base64::Engine;
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let frames: Vec<Value> = images
        .iter()
        .flat_map(|im| {
            [
                json!({"episode": id, "image_b64": b64(im)}),
                json!({"episode": other, "image_b64": b64(im)}),
            ]
        })
        .collect();
    let (status, body) = post(addr, "/v1/frames:batch", &json!({ "frames": frames }));
    assert_eq!(status, 200, "{body}");
    let batched: Vec<f64> = body["results"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["episode"] == id)
        .map(value)
        .collect();
    let gap = |v: &[f64]| {
        v.iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    eprintln!(
        "served images vs vita score: alone {:e}, batched {:e}",
        gap(&alone),
        gap(&batched)
    );
    for t in 0..want.len() {
        assert!(
            (alone[t] - want[t]).abs() < 1e-5,
            "frame {t}: {} vs {}",
            alone[t],
            want[t]
        );
        assert!(
            (batched[t] - want[t]).abs() < 1e-5,
            "frame {t}: {} vs {}",
            batched[t],
            want[t]
        );
    }
}

/// `VmRSS` of a process, in KiB.
fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

#[test]
fn bad_input_floods_disconnects_and_idle_episodes_leave_other_episodes_untouched() {
    let sh = shared();
    let (served, ckpt) = serve_vita(&[
        "--queue-depth",
        "2",
        "--max-wait-ms",
        "40",
        "--idle-timeout",
        "2",
        "--max-frame-bytes",
        "100000",
        "--token",
        "sesame",
    ]);
    let addr = served.addr;
    let auth = Some("sesame");
    let call = |method: &str, path: &str, body: &Value| {
        http_with(
            addr,
            method,
            path,
            "application/json",
            body.to_string().as_bytes(),
            auth,
        )
    };
    // The token: required but for /healthz.
    assert_eq!(http(addr, "GET", "/healthz", "text/plain", b"").0, 200);
    let (status, body) = post(addr, "/v1/episodes", &json!({"task": "x"}));
    assert_eq!(status, 401, "{body}");
    assert!(body["error"]["message"]
        .as_str()
        .unwrap()
        .contains("Bearer"));
    let (status, body) = http_with(
        addr,
        "POST",
        "/v1/episodes",
        "application/json",
        b"{}",
        Some("wrong"),
    );
    assert_eq!(status, 401, "{body}");

    let trajs = trajectories(1);
    let (id_name, rows, text) = &trajs[0];
    let want = scored(&ckpt, &sh.store, id_name);
    let (status, body) = call(
        "POST",
        "/v1/episodes",
        &json!({"task": id_name, "text_embedding": text}),
    );
    assert_eq!(status, 201, "{body}");
    let id = body["id"].as_u64().unwrap();
    let frame_path = format!("/v1/episodes/{id}/frames");
    let d = text.len();
    // Between every good frame of the episode, something wrong: each gets a 4xx naming it.
    // A 1 x 200 strip: small, within every pixel limit, but resizing its short side to the
    // encoder's input would make it 200 times the input's area.
    let strip_png = {
        let mut out = std::io::Cursor::new(Vec::new());
        image::RgbImage::new(200, 1)
            .write_to(&mut out, image::ImageFormat::Png)
            .unwrap();
        out.into_inner()
    };
    let bad: Vec<(u16, &str, String, Vec<u8>, &str)> = vec![
        (
            404,
            "/v1/episodes/999/frames",
            "application/json".into(),
            json!({"embedding": rows[0]}).to_string().into_bytes(),
            "no episode 999",
        ),
        (
            404,
            "/v1/episodes/abc/frames",
            "application/json".into(),
            b"{}".to_vec(),
            "not an episode id",
        ),
        (
            422,
            &frame_path,
            "application/json".into(),
            json!({"embedding": vec![0.5; d + 1]})
                .to_string()
                .into_bytes(),
            "the method needs",
        ),
        // Not what the encoder gives: a vector of ones (norm sqrt(d)), all zeros, and a task
        // embedding of ones would move the value without a word.
        (
            422,
            &frame_path,
            "application/json".into(),
            json!({"embedding": vec![1.0; d]}).to_string().into_bytes(),
            "not 1",
        ),
        (
            422,
            &frame_path,
            "application/json".into(),
            json!({"embedding": vec![0.0; d]}).to_string().into_bytes(),
            "has norm 0.0000",
        ),
        (
            422,
            "/v1/episodes",
            "application/json".into(),
            json!({"task": "t", "text_embedding": vec![1.0; d]})
                .to_string()
                .into_bytes(),
            "text_embedding: has norm",
        ),
        // JSON has no NaN; a number past f32's range is refused as it is parsed.
        (
            400,
            &frame_path,
            "application/json".into(),
            format!("{{\"embedding\": [1e40{}]}}", ", 0.0".repeat(d - 1)).into_bytes(),
            "out of range",
        ),
        (
            400,
            &frame_path,
            "application/json".into(),
            b"{\"embedding\": [0.1,".to_vec(),
            "not the JSON expected",
        ),
        (
            400,
            &frame_path,
            "application/json".into(),
            b"{\"image_b64\": \"x\", \"embedding\": [1]}".to_vec(),
            "exactly one",
        ),
        (
            400,
            &frame_path,
            "application/json".into(),
            b"{\"image_b64\": \"***\"}".to_vec(),
            "not base64",
        ),
        (
            422,
            &frame_path,
            "image/jpeg".into(),
            b"\xFF\xD8 not really a jpeg".to_vec(),
            "cannot be decoded",
        ),
        (
            413,
            &frame_path,
            "image/png".into(),
            vec![7u8; 300_000],
            "larger than --max-frame-bytes",
        ),
        (
            400,
            "/v1/frames:batch",
            "application/json".into(),
            b"{\"frames\": []}".to_vec(),
            "--max-request-frames",
        ),
        (
            400,
            "/v1/episodes",
            "application/json".into(),
            b"{\"task\": \"  \"}".to_vec(),
            "must not be empty",
        ),
        (
            404,
            "/v1/nothing",
            "application/json".into(),
            b"{}".to_vec(),
            "no such route",
        ),
        (
            422,
            &frame_path,
            "image/png".into(),
            strip_png.clone(),
            "aspect ratio",
        ),
        (
            400,
            &frame_path,
            "application/json".into(),
            json!({"episode": 999, "embedding": rows[0]})
                .to_string()
                .into_bytes(),
            "in the path",
        ),
        (
            400,
            "/v1/episodes",
            "application/json".into(),
            json!({"task": "x".repeat(5000)}).to_string().into_bytes(),
            "more than 4096",
        ),
    ];
    // Every bad request, spread between the episode's good frames.
    for (t, row) in rows.iter().enumerate() {
        for (status, path, kind, body_bytes, want_text) in bad.iter().skip(t).step_by(rows.len()) {
            let (got, body) = http_with(addr, "POST", path, kind, body_bytes, auth);
            let message = body["error"]["message"]
                .as_str()
                .unwrap_or_default()
                .to_string();
            assert_eq!(got, *status, "{path}: {body}");
            assert!(message.contains(want_text), "{path}: {message}");
        }
        let (status, body) = call("POST", &frame_path, &json!({"embedding": row}));
        assert_eq!(status, 200, "{body}");
        assert_eq!(
            value(&body).to_bits(),
            want[t].to_bits(),
            "frame {t} after a bad request"
        );
    }

    // A method a route does not take is JSON too; a batch's refused frames keep their episode.
    let (status, body) = http_with(addr, "GET", "/v1/episodes", "text/plain", b"", auth);
    assert_eq!(status, 405, "{body}");
    assert!(body["error"]["message"].is_string(), "{body}");
    let (status, body) = call(
        "POST",
        "/v1/frames:batch",
        &json!({"frames": [{"episode": 999, "embedding": rows[0]}]}),
    );
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["results"][0]["episode"], 999, "{body}");
    assert_eq!(body["results"][0]["error"]["status"], 404, "{body}");

    // A client that sends half a body and goes away, one that sends headers only.
    for cut in [40usize, 0] {
        let mut stream = TcpStream::connect(addr).unwrap();
        let head = format!(
            "POST {frame_path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer sesame\r\n\
             Content-Type: application/json\r\nContent-Length: 100000\r\n\r\n"
        );
        stream.write_all(head.as_bytes()).unwrap();
        stream.write_all(&vec![b' '; cut]).unwrap();
        drop(stream);
    }

    // A flood past the queue depth: some get 429, none an error of another kind, and the
    // server answers afterwards. Against a server whose model is much slower than the
    // decoding of a request (ViT-B/32 frames through VLM-CL): with the tiny encoder the model
    // can keep up with the handlers on a loaded machine, and the queue never fills.
    let vit = vita_tests::encoder_dir("vit-b-32-random");
    let slow = serve(&[
        "--method",
        "vlm-cl",
        "--encoder",
        s(&vit),
        "--queue-depth",
        "2",
        "--max-batch",
        "4",
        "--token",
        "sesame",
    ]);
    let (status, body) = http_with(
        slow.addr,
        "POST",
        "/v1/episodes",
        "application/json",
        json!({"task": "flood"}).to_string().as_bytes(),
        auth,
    );
    assert_eq!(status, 201, "{body}");
    let flood_path = format!("/v1/episodes/{}/frames", body["id"]);
    // Images, all 48 sent at once: each client connects and writes its request but the last
    // byte, then all write that byte together.
    let frames_dir = tempfile::tempdir().unwrap();
    let (_, images) = frames_folder(frames_dir.path());
    let together = std::sync::Barrier::new(48);
    let flood_addr = slow.addr;
    let statuses: Vec<u16> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..48)
            .map(|i| {
                let (path, image, together) = (&flood_path, &images[i % images.len()], &together);
                scope.spawn(move || {
                    let mut request = format!(
                        "POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer sesame\r\n\
                         Content-Type: image/jpeg\r\nContent-Length: {}\r\n\
                         Connection: close\r\n\r\n",
                        image.len()
                    )
                    .into_bytes();
                    request.extend_from_slice(image);
                    let mut stream = TcpStream::connect(flood_addr).unwrap();
                    let (head, last) = request.split_at(request.len() - 1);
                    stream.write_all(head).unwrap();
                    together.wait();
                    stream.write_all(last).unwrap();
                    let mut answer = String::new();
                    let _ = stream.read_to_string(&mut answer);
                    let code = answer.split_whitespace().nth(1).unwrap_or("0");
                    code.parse::<u16>().unwrap_or(0)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(
        statuses.iter().all(|s| *s == 200 || *s == 429),
        "{statuses:?}"
    );
    let refused = statuses.iter().filter(|s| **s == 429).count();
    eprintln!(
        "flood: {} of 48 served, {refused} refused (429)",
        48 - refused
    );
    assert!(refused > 0, "no 429 with queue depth 2: {statuses:?}");
    let (status, metrics) = http_with(flood_addr, "GET", "/metrics", "text/plain", b"", auth);
    let metrics = metrics.as_str().unwrap().to_string();
    assert_eq!(status, 200);
    for want in [
        "vita_rejected_total",
        "vita_batch_frames_bucket",
        "vita_requests_total{route=\"/v1/episodes/{id}/frames\",status=\"429\"}",
    ] {
        assert!(metrics.contains(want), "{want} in\n{metrics}");
    }

    // Idle episodes are evicted, then named so.
    std::thread::sleep(Duration::from_millis(3500));
    let (status, body) = call("POST", &frame_path, &json!({"embedding": rows[0]}));
    assert_eq!(status, 404, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("evicted"),
        "{body}"
    );
    let (_, health) = http(addr, "GET", "/healthz", "text/plain", b"");
    assert_eq!(health["episodes"], 0, "{health}");

    let (_, body) = call(
        "POST",
        "/v1/episodes/2/frames",
        &json!({"embedding": rows[0]}),
    );
    assert_eq!(body["error"]["status"], 404, "{body}");
}

#[test]
fn a_small_load_test_reports_throughput_and_latency_and_episodes_agree() {
    let (served, _) = serve_vita(&[]);
    let addr = served.addr;
    let (dir, (episodes, frames)) = (tempfile::tempdir().unwrap(), (8usize, 12usize));
    let (_, images) = frames_folder(dir.path());
    let task = "put the block in the bowl";
    // Every client sends the same frames, so every episode must get the same values.
    let start = Instant::now();
    let results: Vec<(Vec<f64>, Vec<Duration>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..episodes)
            .map(|_| {
                let images = &images;
                scope.spawn(move || {
                    let (_, body) = post(addr, "/v1/episodes", &json!({ "task": task }));
                    let id = body["id"].as_u64().unwrap();
                    let (mut values, mut took) = (Vec::new(), Vec::new());
                    for image in images.iter().cycle().take(frames) {
                        let t0 = Instant::now();
                        let (status, body) = http(
                            addr,
                            "POST",
                            &format!("/v1/episodes/{id}/frames"),
                            "image/jpeg",
                            image,
                        );
                        took.push(t0.elapsed());
                        assert_eq!(status, 200, "{body}");
                        values.push(value(&body));
                    }
                    let (status, _) = http(
                        addr,
                        "DELETE",
                        &format!("/v1/episodes/{id}"),
                        "text/plain",
                        b"",
                    );
                    assert_eq!(status, 200);
                    (values, took)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let wall = start.elapsed();
    // The encoder rounds a frame by the batch it lands in (libtorch's matrix products), so
    // episodes whose frames were batched differently agree to a few ulps, not bit for bit.
    let mut gap = 0f64;
    for (values, _) in &results[1..] {
        for (a, b) in values.iter().zip(&results[0].0) {
            gap = gap.max((a - b).abs());
        }
    }
    assert!(
        gap < 1e-5,
        "concurrent episodes of the same frames differ by {gap}"
    );
    let mut latencies: Vec<Duration> = results.iter().flat_map(|r| r.1.clone()).collect();
    latencies.sort();
    let pct = |p: f64| latencies[((latencies.len() - 1) as f64 * p) as usize];
    eprintln!(
        "load test (tiny encoder, {episodes} episodes x {frames} frames, debug build): {:.0} frames/s, p50 {:?}, p99 {:?}; episodes differ by at most {gap:e}",
        (episodes * frames) as f64 / wall.as_secs_f64(),
        pct(0.5),
        pct(0.99)
    );
    // Memory: a second round of many short episodes costs no more than the first.
    let pid = served.child.id();
    let (rows, text) = (&trajectories(1)[0].1, trajectories(1)[0].2.clone());
    let call = |method: &str, path: &str, body: &Value| {
        http(
            addr,
            method,
            path,
            "application/json",
            body.to_string().as_bytes(),
        )
    };
    let round = || {
        let ids: Vec<u64> = (0..300)
            .map(|_| {
                let (_, b) = call(
                    "POST",
                    "/v1/episodes",
                    &json!({"task": "m", "text_embedding": text}),
                );
                b["id"].as_u64().unwrap()
            })
            .collect();
        for id in &ids {
            for row in &rows[..3] {
                assert_eq!(
                    call(
                        "POST",
                        &format!("/v1/episodes/{id}/frames"),
                        &json!({"embedding": row})
                    )
                    .0,
                    200
                );
            }
            assert_eq!(
                call("DELETE", &format!("/v1/episodes/{id}"), &json!({})).0,
                200
            );
        }
        rss_kib(pid)
    };
    let (first, second) = (round(), round());
    eprintln!(
        "vita serve RSS after 300 episodes opened and closed: {first} KiB, after 600: {second} KiB"
    );
    assert!(
        second < first + 4096,
        "RSS grew from {first} to {second} KiB"
    );
    let (_, health) = http(addr, "GET", "/healthz", "text/plain", b"");
    assert_eq!(health["episodes"], 0, "{health}");
    let (_, body) = call(
        "POST",
        "/v1/episodes/9/frames",
        &json!({"embedding": rows[0]}),
    );
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("deleted"),
        "{body}"
    );
}

#[test]
fn the_python_client_and_the_gymnasium_wrapper_run_against_a_live_server() {
    let (served, _) = serve_vita(&["--token", "tok"]);
    let url = format!("http://{}", served.addr);
    let scripts = vita_tests::root().join("scripts/serve");
    // The client: an array frame and its PNG bytes score alike, alone and in a batch;
    // errors carry the server's status and message.
    let code = r#"
import json, sys
sys.path.insert(0, sys.argv[1])
from vita_client import VitaClient, VitaError, png_bytes
client = VitaClient(sys.argv[2], token="tok")
assert client.health()["method"] == "vita"
rgb = bytes((i * 7) % 256 for i in range(32 * 24 * 3))
a, b = client.episode("put the block in the bowl"), client.episode("put the block in the bowl")
first = a.frame(png_bytes(rgb, 24, 32))
both = client.batch([(b, png_bytes(rgb, 24, 32)), (a, png_bytes(rgb, 24, 32))])
assert both[0]["value"] == first["value"] and both[0]["t"] == 0, both
assert both[1]["t"] == 1, both
a.close()
b.close()
try:
    a.frame(png_bytes(rgb, 24, 32))
    raise SystemExit("a closed episode answered")
except VitaError as e:
    assert e.status == 404 and "deleted" in e.message, e
try:
    VitaClient(sys.argv[2]).episode("x")
    raise SystemExit("no token, yet an answer")
except VitaError as e:
    assert e.status == 401, e
print(json.dumps({"value": first["value"]}))
"#;
    let out = vita_tests::python_ok(["-c", code, s(&scripts), &url]);
    let told: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(told["value"].as_f64().unwrap() > 0.0);
    if let Err(why) = vita_tests::python_probe("import gymnasium, numpy") {
        eprintln!("skipping the gymnasium wrapper: {why}");
        return;
    }
    let out = vita_tests::python_ok([
        s(&scripts.join("gym_vita_reward.py")),
        "--url",
        &url,
        "--token",
        "tok",
        "--steps",
        "6",
    ]);
    let steps: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(steps.len(), 7, "{steps:?}");
    for (t, pair) in steps.windows(2).enumerate() {
        assert_eq!(pair[1]["t"], t + 1);
        let delta = pair[1]["value"].as_f64().unwrap() - pair[0]["value"].as_f64().unwrap();
        assert_eq!(pair[1]["reward"].as_f64().unwrap(), delta, "step {}", t + 1);
        assert!(pair[1]["env_reward"].is_number());
    }
    let (_, health) = http(served.addr, "GET", "/healthz", "text/plain", b"");
    assert_eq!(
        health["episodes"], 0,
        "the wrapper's close() deletes its episode: {health}"
    );
}

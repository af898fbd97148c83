//! IPC latency, in one run (`cargo bench --bench ipc`; `-- --samples N --e2e-frames M`):
//! 1. one-way latency publisher send -> subscriber receive (WaitSet wake-up) with iceoryx2,
//!    for a 16-point and a 2 MiB (131,072-point) sweep, against the same bytes over a Unix
//!    domain socket (a copy into the receiver) as the baseline. Sender and receiver are
//!    separate processes (this bench re-executes itself as the receiver); both stamp the
//!    wall clock, which is the same clock in both processes. Sends are 2 ms apart so every
//!    sample is a fresh wake-up;
//! 2. the cost of writing a 2 MiB sweep into a loaned sample (what a driver pays);
//! 3. end-to-end sweep -> pose latency: `houghlo track` (release binary) in its own process
//!    tracking simulated urban sweeps published at 10 Hz.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use houghlo::ipc::Endpoints;
use houghlo::ipc::lidar::{self, PublishOptions};
use houghlo::ipc::messages::{SweepHeader, wall_ns};
use houghlo::odometry::record::Percentiles;
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::source::SimSource;
use houghlo::{Config, RawPoint};
use iceoryx2::prelude::*;

const BIG: usize = 131_072; // 2 MiB of [f32; 4]
const STOP: u32 = 0xdead;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn cfg_for(prefix: &str, points: usize) -> Config {
    let mut cfg = Config::default();
    cfg.ipc.prefix = prefix.to_string();
    cfg.capacity.max_points = points.max(1);
    cfg
}

fn main() {
    match std::env::var("HOUGHLO_BENCH_ROLE").as_deref() {
        Ok("iox") => iox_receiver(),
        Ok("uds") => uds_receiver(),
        _ => parent(),
    }
}

/// Child: receives sweeps on a WaitSet wake-up, prints one latency (ns) per line.
fn iox_receiver() {
    let prefix = std::env::var("HOUGHLO_BENCH_PREFIX").unwrap();
    let points: usize = std::env::var("HOUGHLO_BENCH_POINTS")
        .unwrap()
        .parse()
        .unwrap();
    let ep = Endpoints::open("houghlo-bench-recv", &cfg_for(&prefix, points)).unwrap();
    let sub = ep.sweep_subscriber().unwrap();
    let listener = ep.sweep_listener().unwrap();
    let ws = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
    let guard = ws.attach_notification(&listener).unwrap();
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready").unwrap();
    out.flush().unwrap();
    let mut lat = Vec::with_capacity(100_000);
    let mut checksum = 0.0f32;
    ws.wait_and_process(|id| {
        if id.has_event_from(&guard) {
            let _ = listener.try_wait(|_| {});
            while let Ok(Some(s)) = sub.receive() {
                let now = wall_ns();
                let h = *s.user_header();
                if h.reserved == STOP {
                    return CallbackProgression::Stop;
                }
                lat.push(now.saturating_sub(h.sent_ns));
                // Touch one point so the sample is really there (zero copy: no more).
                checksum += s.payload()[s.payload().len() - 1][0];
            }
        }
        CallbackProgression::Continue
    })
    .unwrap();
    for l in lat {
        writeln!(out, "{l}").unwrap();
    }
    eprintln!("checksum {checksum}");
}

/// Child: receives length-prefixed sweeps on a Unix socket into its own buffer.
fn uds_receiver() {
    let path = std::env::var("HOUGHLO_BENCH_SOCKET").unwrap();
    let listener = UnixListener::bind(&path).unwrap();
    println!("ready");
    std::io::stdout().flush().unwrap();
    let (mut s, _) = listener.accept().unwrap();
    let mut buf = vec![0u8; BIG * 16];
    let mut lat = Vec::with_capacity(100_000);
    loop {
        let mut head = [0u8; 16];
        s.read_exact(&mut head).unwrap();
        let sent = u64::from_le_bytes(head[..8].try_into().unwrap());
        let len = u64::from_le_bytes(head[8..].try_into().unwrap()) as usize;
        if len == 0 {
            break;
        }
        s.read_exact(&mut buf[..len]).unwrap();
        lat.push(wall_ns().saturating_sub(sent));
    }
    let mut out = std::io::stdout().lock();
    for l in lat {
        writeln!(out, "{l}").unwrap();
    }
}

struct Receiver {
    child: Child,
    lines: std::io::Lines<BufReader<std::process::ChildStdout>>,
}

impl Receiver {
    fn spawn(role: &str, env: &[(&str, String)]) -> Receiver {
        let mut cmd = Command::new(std::env::current_exe().unwrap());
        cmd.env("HOUGHLO_BENCH_ROLE", role).stdout(Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        assert_eq!(lines.next().unwrap().unwrap(), "ready");
        Receiver { child, lines }
    }

    /// Latencies in microseconds, after the child finished.
    fn finish(mut self) -> Vec<f64> {
        let v = self
            .lines
            .by_ref()
            .map(|l| l.unwrap().parse::<f64>().unwrap() * 1e-3)
            .collect();
        self.child.wait().unwrap();
        v
    }
}

fn iox_run(points: usize, samples: usize, fill_ms: &mut Vec<f64>) -> Vec<f64> {
    let prefix = format!("houghlo-bench/{}/{points}", std::process::id());
    let rx = Receiver::spawn(
        "iox",
        &[
            ("HOUGHLO_BENCH_PREFIX", prefix.clone()),
            ("HOUGHLO_BENCH_POINTS", points.to_string()),
        ],
    );
    let ep = Endpoints::open("houghlo-bench-send", &cfg_for(&prefix, points)).unwrap();
    let publisher = ep.sweep_publisher().unwrap();
    let notifier = ep.sweep_notifier().unwrap();
    while ep.sweep_subscribers() == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let src: Vec<RawPoint> = (0..points).map(|i| [i as f32, 1.0, 2.0, 0.5]).collect();
    for k in 0..samples + 20 {
        let t = Instant::now();
        let sample = publisher.loan_slice_uninit(points).unwrap();
        let mut sample = sample.write_from_slice(&src);
        if k >= 20 {
            fill_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        *sample.user_header_mut() = SweepHeader {
            seq: k as u64,
            point_count: points as u32,
            ..SweepHeader::default()
        };
        sample.user_header_mut().sent_ns = wall_ns();
        sample.send().unwrap();
        notifier.notify().unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut sample = publisher
        .loan_slice_uninit(points)
        .unwrap()
        .write_from_slice(&src);
    sample.user_header_mut().reserved = STOP;
    sample.send().unwrap();
    notifier.notify().unwrap();
    let mut v = rx.finish();
    v.drain(..20.min(v.len())); // warm-up
    v
}

fn uds_run(points: usize, samples: usize) -> Vec<f64> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.sock");
    let rx = Receiver::spawn(
        "uds",
        &[("HOUGHLO_BENCH_SOCKET", path.display().to_string())],
    );
    let mut s = UnixStream::connect(&path).unwrap();
    let src: Vec<RawPoint> = (0..points).map(|i| [i as f32, 1.0, 2.0, 0.5]).collect();
    let bytes: &[u8] = bytemuck::cast_slice(&src);
    for _ in 0..samples + 20 {
        let mut head = [0u8; 16];
        head[..8].copy_from_slice(&wall_ns().to_le_bytes());
        head[8..].copy_from_slice(&(bytes.len() as u64).to_le_bytes());
        s.write_all(&head).unwrap();
        s.write_all(bytes).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    s.write_all(&[0u8; 16]).unwrap();
    let mut v = rx.finish();
    v.drain(..20.min(v.len()));
    v
}

fn row(name: &str, v: &[f64]) {
    let p = Percentiles::of(v);
    println!(
        "{name:<28} {:>9.1} {:>9.1} {:>9.1} {:>7}",
        p.p50,
        p.p99,
        p.max,
        v.len()
    );
}

fn parent() {
    let samples = arg("--samples", 1000);
    let e2e_frames = arg("--e2e-frames", 40);
    println!("one-way latency send -> receive, {samples} samples 2 ms apart (us)");
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>7}",
        "", "p50", "p99", "max", "n"
    );
    let mut fill_small = Vec::new();
    let mut fill_big = Vec::new();
    row("iceoryx2 16 points", &iox_run(16, samples, &mut fill_small));
    row("iceoryx2 2 MiB", &iox_run(BIG, samples, &mut fill_big));
    row("unix socket 16 points", &uds_run(16, samples));
    row("unix socket 2 MiB (copy)", &uds_run(BIG, samples));
    let f = Percentiles::of(&fill_big);
    println!(
        "writing a 2 MiB sweep into the loaned sample: p50 {:.3} ms, p99 {:.3} ms",
        f.p50, f.p99
    );

    // End to end: the release `houghlo track` in its own process.
    let prefix = format!("houghlo-bench/{}/e2e", std::process::id());
    let mut track = Command::new(env!("CARGO_BIN_EXE_houghlo"))
        .args(["track", "--prefix", &prefix])
        .stderr(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let spec = SimSpec {
        frames: Some(e2e_frames),
        ..SimSpec::preset(ScenePreset::Urban)
    };
    let mut source = SimSource::new(Simulator::new(&spec).unwrap());
    let cfg = cfg_for(&prefix, Config::default().capacity.max_points);
    let ep = Endpoints::open("houghlo-bench-e2e", &cfg).unwrap();
    let opts = PublishOptions {
        rate_hz: 10.0,
        pose_timeout: Duration::from_secs(10),
        ..PublishOptions::default()
    };
    let r = lidar::publish(&ep, &mut source, &opts, &mut |_| {}).unwrap();
    let _ = Command::new("kill")
        .args(["-TERM", &track.id().to_string()])
        .status();
    track.wait().unwrap();
    let l = Percentiles::of(&r.latency_ms);
    let o = Percentiles::of(&r.odometry_ms);
    println!(
        "end-to-end sweep -> pose, simulated urban sweeps at 10 Hz, {} sweeps ({} poses, {} skipped): \
         p50 {:.1} ms, p99 {:.1} ms (Odometry::push p50 {:.1} ms, p99 {:.1} ms)",
        r.sent, r.poses, r.skipped_by_tracker, l.p50, l.p99, o.p50, o.p99
    );
}

//! A stop signal that lands between an agent's last look at the
//! termination flag and its futex wait must still end that wait: the wait
//! has no timeout. Its own test binary, because the signal sets the
//! process-wide termination flag that other tests' loops read.

use std::time::{Duration, Instant};

use formica_node::bell::Bells;
use formica_node::signals;

#[test]
fn a_stop_signal_before_the_wait_ends_it_at_once() {
    let path = std::env::temp_dir().join(format!("formica-stop-bell-{}", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let bells = Bells::open_at(&path, 2).expect("open doorbells");
    signals::install();
    let mut seen = bells.listen(1);
    bells.ring_on_stop(1);
    assert!(!signals::terminated());
    // The agent looked at the flag (false) and is about to wait: the
    // signal comes now.
    // SAFETY: raise has no memory effects; the handler is installed.
    unsafe { libc::raise(libc::SIGTERM) };
    assert!(signals::terminated());
    // A limit only so that a lost ring fails here instead of hanging.
    let limit = Some(Duration::from_secs(10));
    let t = Instant::now();
    assert!(
        bells.wait(1, &mut seen, limit),
        "the stop signal did not ring the bell"
    );
    assert!(t.elapsed() < Duration::from_secs(5));
    // A signal during the wait ends it too.
    let waiter = std::thread::spawn(move || {
        let t = Instant::now();
        let woke = bells.wait(1, &mut seen, limit);
        (woke && t.elapsed() < Duration::from_secs(5), bells)
    });
    std::thread::sleep(Duration::from_millis(50));
    // SAFETY: as above.
    unsafe { libc::raise(libc::SIGUSR1) };
    let (woke, bells) = waiter.join().expect("waiter");
    assert!(woke, "a stop signal during the wait did not end it");
    // The other agent's bell did not move.
    let mut other = bells.listen(0);
    assert!(!bells.wait(0, &mut other, Some(Duration::from_millis(10))));
    drop(bells);
    let _ = std::fs::remove_file(path);
}

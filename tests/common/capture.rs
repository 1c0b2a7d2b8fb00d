//! A UDP capture on 127.0.0.1: every datagram that arrives, until stopped (the replay tests
//! compare the OSC a bridge sent byte for byte).

#![allow(dead_code)] // each test binary uses the part it needs

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Captures raw datagrams on 127.0.0.1 until stopped.
pub struct Capture {
    /// `127.0.0.1:PORT` to send to.
    pub addr: String,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Vec<Vec<u8>>>,
}

impl Capture {
    /// Binds an ephemeral port and starts reading.
    pub fn start() -> Capture {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let _ = socket2::SockRef::from(&sock).set_recv_buffer_size(8 << 20);
        let addr = sock.local_addr().unwrap().to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut got = Vec::new();
            let mut buf = vec![0u8; 65_536];
            let mut idle_after_stop = 0;
            loop {
                match sock.recv(&mut buf) {
                    Ok(n) => got.push(buf[..n].to_vec()),
                    Err(_) if st.load(Ordering::Acquire) => {
                        idle_after_stop += 1;
                        if idle_after_stop >= 5 {
                            break;
                        }
                    }
                    Err(_) => {}
                }
            }
            got
        });
        Capture { addr, stop, thread }
    }

    /// Stops once the socket has been quiet for 5 reads (100 ms) and returns the datagrams.
    pub fn stop(self) -> Vec<Vec<u8>> {
        self.stop.store(true, Ordering::Release);
        self.thread.join().unwrap()
    }
}

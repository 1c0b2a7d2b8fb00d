//! `common::udp::process_udp_drops` sees the kernel's drops: the delivery tests rely on it to
//! tell datagrams lost on a full receive buffer (a loaded machine) from frames never sent. In a
//! binary of its own, because it drops thousands of datagrams on purpose and the count is per
//! process.

mod common;

use common::udp::process_udp_drops;

#[test]
fn kernel_drops_on_a_full_receive_buffer_are_counted() {
    use std::net::UdpSocket;
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let before = process_udp_drops();
    // Nobody reads `rx`: once its buffer is full the kernel drops and counts.
    let payload = [0u8; 1400];
    for _ in 0..5000 {
        let _ = tx.send_to(&payload, rx.local_addr().unwrap());
    }
    assert!(process_udp_drops() > before);
}

fn main() {
    eprintln!("facebridge-sim: not built yet");
    std::process::exit(2);
}

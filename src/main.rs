fn main() {
    eprintln!("facebridge: not built yet");
    std::process::exit(2);
}

use clap::Parser;

fn main() {
    let cli = flowmatch::cli::Cli::parse();
    if let Err(e) = flowmatch::cli::run(cli) {
        eprint!("error: {e}");
        let mut src = e.source();
        while let Some(s) = src {
            eprint!(": {s}");
            src = s.source();
        }
        eprintln!();
        std::process::exit(2);
    }
}

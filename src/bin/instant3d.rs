//! The native command-line front end over the same library as the page.
fn main() {}

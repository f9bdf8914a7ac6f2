// ale-sys builds ALE (C++) as a static library but does not link the C++ standard library.
fn main() {
    println!("cargo:rustc-link-lib=stdc++");
}

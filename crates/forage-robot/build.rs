//! Builds the shim over Debian's libapriltag (`native/tags.c`) and links the library.

fn main() {
    let header = std::path::Path::new("/usr/include/apriltag/apriltag.h");
    if !header.exists() {
        panic!("{} is missing: install Debian's libapriltag-dev (`make apriltag` does)", header.display());
    }
    println!("cargo:rerun-if-changed=native/tags.c");
    cc::Build::new().file("native/tags.c").flag_if_supported("-Wall").flag_if_supported("-Wextra").warnings_into_errors(true).compile("forage_tags");
    println!("cargo:rustc-link-lib=apriltag");
    println!("cargo:rustc-link-lib=apriltag-utils"); // image_u8_* lives there
}

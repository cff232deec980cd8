//! Texture decoding (PNG, JPEG, …) with the pixel limit checked before decoding.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = matany_mesh::Limits { max_texture_pixels: 1 << 22, ..matany_mesh::Limits::default() };
    let _ = matany_formats::image_io::decode_image(data, std::path::Path::new("fuzz.png"), &matany_mesh::Location::File, &limits);
});

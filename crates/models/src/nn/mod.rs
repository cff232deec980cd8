//! Building blocks with diffusers' semantics and key names: attention and transformer
//! blocks, ResNet blocks, U-Net blocks. The kernels under them are `matany-kernels`.

pub mod attention;
pub mod blocks;
pub mod resnet;

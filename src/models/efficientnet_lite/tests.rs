//! Tests of the efficientnet_lite module.

use super::*;

#[test]
fn lite0_has_the_published_layout() {
    let cfg = EfficientNetLiteConfig::lite0();
    assert_eq!(cfg.blocks.len(), 16);
    assert_eq!(cfg.stride_after(10), 16);
    assert_eq!(cfg.channels_after(10), 112);
    assert_eq!(cfg.stride_after(15), 32);
    assert_eq!(cfg.channels_after(15), 320);
    assert_eq!(cfg.last_stride16_block(), 10);
}

#[test]
fn lite1_and_lite2_scale_lite0_as_tensorflow_does() {
    // Block widths of the published checkpoints (`_blocks.N._project_conv.weight` of the PyPI wheels).
    let widths =
        |c: &EfficientNetLiteConfig| c.blocks.iter().map(|b| b.out_channels).collect::<Vec<_>>();
    let lite1 = EfficientNetLiteConfig::lite1();
    assert_eq!(
        widths(&lite1),
        [
            16, 24, 24, 24, 40, 40, 40, 80, 80, 80, 80, 112, 112, 112, 112, 192, 192, 192, 192,
            192, 320
        ]
    );
    let lite2 = EfficientNetLiteConfig::lite2();
    assert_eq!(
        widths(&lite2),
        [
            16, 24, 24, 24, 48, 48, 48, 88, 88, 88, 88, 120, 120, 120, 120, 208, 208, 208, 208,
            208, 352
        ]
    );
    for cfg in [&lite1, &lite2] {
        assert_eq!(cfg.last_stride16_block(), 14);
        assert_eq!(cfg.stride_after(20), 32);
        assert_eq!((cfg.stem_channels, cfg.head_channels), (32, 1280));
    }
    for name in EFFICIENTNET_LITE_NAMES {
        assert!(EfficientNetLiteConfig::by_name(name).is_some());
    }
    assert!(EfficientNetLiteConfig::by_name("efficientnet-b0").is_none());
}

#[test]
fn same_padding_follows_tensorflow() {
    let conv = |k, stride| FoldedConv {
        weight: vec![],
        bias: vec![],
        out_ch: 1,
        in_ch: 1,
        k,
        stride,
        depthwise: true,
        kernel: None,
    };
    // Stride 2 on an even side: one row of padding in all for k = 3, three for k = 5, the smaller half
    // first.
    assert_eq!(conv(3, 2).same_padding(128), (0, 64));
    assert_eq!(conv(5, 2).same_padding(16), (1, 8));
    assert_eq!(conv(5, 1).same_padding(8), (2, 8));
    assert_eq!(conv(3, 1).same_padding(8), (1, 8));
}

#[test]
fn depthwise_matches_a_direct_convolution() {
    // c channels of 7 × 6 (interleaved), k = 3 and 5, strides 1 and 2: the tap-major loop against the plain
    // formula with TensorFlow's padding, on one thread and on two. 3 channels run the scalar tail only, 19 a
    // block of 16 and the tail, 83 all three kinds.
    for (k, stride, c) in [
        (3, 1, 3),
        (5, 1, 3),
        (3, 2, 3),
        (5, 2, 3),
        (3, 1, 19),
        (5, 2, 83),
    ] {
        let (h, w) = (7, 6);
        let planar_w: Vec<f32> = (0..c * k * k).map(|i| ((i * 5) % 7) as f32 - 3.0).collect();
        let mut taps = vec![0f32; c * k * k];
        for ch in 0..c {
            for t in 0..k * k {
                taps[t * c + ch] = planar_w[ch * k * k + t];
            }
        }
        let conv = FoldedConv {
            weight: taps,
            bias: vec![0.0; c],
            out_ch: c,
            in_ch: c,
            k,
            stride,
            depthwise: true,
            kernel: None,
        };
        let x: Vec<f32> = (0..c * h * w).map(|i| ((i * 3) % 11) as f32).collect();
        let (y, oh, ow) = conv.depthwise_with(DepthwiseKernel::best(), &x, h, w, false, 1);
        let (py, _) = conv.same_padding(h);
        let (px, _) = conv.same_padding(w);
        for ch in 0..c {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut want = 0f32;
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * stride + ky) as isize - py as isize;
                            let ix = (ox * stride + kx) as isize - px as isize;
                            if iy >= 0 && iy < h as isize && ix >= 0 && ix < w as isize {
                                want += planar_w[(ch * k + ky) * k + kx]
                                    * x[(iy as usize * w + ix as usize) * c + ch];
                            }
                        }
                    }
                    assert_eq!(y[(oy * ow + ox) * c + ch], want, "k {k} s {stride}");
                }
            }
        }
        let (y2, _, _) = conv.depthwise_with(DepthwiseKernel::best(), &x, h, w, false, 2);
        assert_eq!(y, y2);
        // The portable loop (what a CPU without FMA runs) gives the same (integer) sums.
        let (y3, _, _) = conv.depthwise_with(DepthwiseKernel::Plain, &x, h, w, false, 1);
        assert_eq!(y, y3);
        // Bias and ReLU6, folded into every kind of block, on both kernels: clamp(sum + bias, 0, 6).
        let biased = FoldedConv {
            bias: (0..c).map(|ch| ch as f32 % 5.0 - 2.0).collect(),
            ..conv.clone()
        };
        let want: Vec<f32> = y
            .iter()
            .enumerate()
            .map(|(i, v)| (v + biased.bias[i % c]).clamp(0.0, 6.0))
            .collect();
        for kernel in [DepthwiseKernel::best(), DepthwiseKernel::Plain] {
            let (got, _, _) = biased.depthwise_with(kernel, &x, h, w, true, 1);
            assert_eq!(got, want, "k {k} s {stride} c {c}, bias and ReLU6");
        }
    }
}

//! SSD anchors and box decoding, as TensorFlow's object detection API (`ssd_anchor_generator`,
//! `faster_rcnn_box_coder`) and MediaPipe's `SsdAnchorsCalculator` /
//! `TfLiteTensorsToDetectionsCalculator` define them.
//!
//! All coordinates here are normalised to the model input: 0..1 over its height and width.

/// A box in normalised input coordinates (0..1), `y` down. Not clipped: decoding can give
/// coordinates just outside the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxNorm {
    pub y_min: f32,
    pub x_min: f32,
    pub y_max: f32,
    pub x_max: f32,
}

impl BoxNorm {
    pub fn area(&self) -> f32 {
        (self.y_max - self.y_min).max(0.0) * (self.x_max - self.x_min).max(0.0)
    }

    /// Intersection over union; 0 when either box is empty.
    pub fn iou(&self, other: &BoxNorm) -> f32 {
        let h = (self.y_max.min(other.y_max) - self.y_min.max(other.y_min)).max(0.0);
        let w = (self.x_max.min(other.x_max) - self.x_min.max(other.x_min)).max(0.0);
        let inter = h * w;
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// One anchor: a prior box, centre and size normalised to the input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub y_center: f32,
    pub x_center: f32,
    pub height: f32,
    pub width: f32,
}

/// How SSD's anchors are laid out over its feature maps.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorSpec {
    pub input_height_px: u32,
    pub input_width_px: u32,
    /// Scale of the first and last layer's anchors, as a fraction of the input side.
    pub min_scale: f32,
    pub max_scale: f32,
    /// One stride per feature-map layer, input pixels per feature-map cell; the map is
    /// `ceil(input / stride)` cells a side.
    pub strides_px: Vec<u32>,
    /// Width / height of the anchors of every cell beyond the lowest layer.
    pub aspect_ratios: Vec<f32>,
    /// The lowest layer has only 3 anchors: (scale 0.1, 1:1), (scale, 2:1), (scale, 1:2).
    pub reduce_boxes_in_lowest_layer: bool,
    /// Adds one anchor of this aspect ratio at the scale halfway (geometrically) to the next
    /// layer's; 0 adds none.
    pub interpolated_scale_aspect_ratio: f32,
    /// Anchor centres within a cell, as a fraction of the cell (0.5: the centre).
    pub anchor_offset_x: f32,
    pub anchor_offset_y: f32,
}

impl AnchorSpec {
    /// The standard SSD-MobileNetV2 300×300 layout (TF's `ssd_mobilenet_v2_coco` config, and
    /// MediaPipe's for its OIDv4 detector): 6 layers of 19, 10, 5, 3, 2, 1 cells a side, 3 anchors
    /// a cell on the lowest and 6 elsewhere, 1917 in all.
    pub fn ssd_mobilenet_v2_300() -> Self {
        Self {
            input_height_px: 300,
            input_width_px: 300,
            min_scale: 0.2,
            max_scale: 0.95,
            strides_px: vec![16, 32, 64, 128, 256, 512],
            aspect_ratios: vec![1.0, 2.0, 0.5, 3.0, 0.3333],
            reduce_boxes_in_lowest_layer: true,
            interpolated_scale_aspect_ratio: 1.0,
            anchor_offset_x: 0.5,
            anchor_offset_y: 0.5,
        }
    }

    fn scale(&self, layer: usize) -> f32 {
        let n = self.strides_px.len();
        if n <= 1 {
            return (self.min_scale + self.max_scale) / 2.0;
        }
        self.min_scale + (self.max_scale - self.min_scale) * layer as f32 / (n - 1) as f32
    }

    /// Every anchor, in the order SSD's head emits its predictions: layer by layer, then feature
    /// map rows, columns, and the anchors of a cell.
    pub fn generate(&self) -> Vec<Anchor> {
        let n_layers = self.strides_px.len();
        let mut anchors = Vec::new();
        let mut layer = 0;
        while layer < n_layers {
            // Layers sharing a stride share one feature map (not the case for SSD-MobileNetV2,
            // but the TF generator allows it), so their anchors are interleaved per cell.
            let mut shapes: Vec<(f32, f32)> = Vec::new(); // (scale, aspect ratio)
            let mut last = layer;
            while last < n_layers && self.strides_px[last] == self.strides_px[layer] {
                let scale = self.scale(last);
                if last == 0 && self.reduce_boxes_in_lowest_layer {
                    shapes.extend([(0.1, 1.0), (scale, 2.0), (scale, 0.5)]);
                } else {
                    shapes.extend(self.aspect_ratios.iter().map(|&ar| (scale, ar)));
                    if self.interpolated_scale_aspect_ratio > 0.0 {
                        let next = if last + 1 == n_layers {
                            1.0
                        } else {
                            self.scale(last + 1)
                        };
                        shapes.push(((scale * next).sqrt(), self.interpolated_scale_aspect_ratio));
                    }
                }
                last += 1;
            }
            let stride = self.strides_px[layer].max(1);
            let n_rows = self.input_height_px.div_ceil(stride);
            let n_cols = self.input_width_px.div_ceil(stride);
            for row in 0..n_rows {
                for col in 0..n_cols {
                    for &(scale, aspect) in &shapes {
                        let ratio_sqrt = aspect.sqrt();
                        anchors.push(Anchor {
                            y_center: (row as f32 + self.anchor_offset_y) / n_rows as f32,
                            x_center: (col as f32 + self.anchor_offset_x) / n_cols as f32,
                            height: scale / ratio_sqrt,
                            width: scale * ratio_sqrt,
                        });
                    }
                }
            }
            layer = last;
        }
        anchors
    }
}

/// The box coder's scales: encodings are `(ty, tx, th, tw)` with
/// `y_center = ty / y * anchor.height + anchor.y_center` and `height = exp(th / h) * anchor.height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxScales {
    pub y: f32,
    pub x: f32,
    pub h: f32,
    pub w: f32,
}

impl BoxScales {
    /// TF's Faster R-CNN box coder as SSD uses it: 10, 10, 5, 5.
    pub const SSD: BoxScales = BoxScales {
        y: 10.0,
        x: 10.0,
        h: 5.0,
        w: 5.0,
    };
}

/// Decode one raw box encoding `[ty, tx, th, tw]` against its anchor.
pub fn decode_box(encoding: [f32; 4], anchor: &Anchor, scales: &BoxScales) -> BoxNorm {
    let [ty, tx, th, tw] = encoding;
    let y_center = ty / scales.y * anchor.height + anchor.y_center;
    let x_center = tx / scales.x * anchor.width + anchor.x_center;
    let height = (th / scales.h).exp() * anchor.height;
    let width = (tw / scales.w).exp() * anchor.width;
    BoxNorm {
        y_min: y_center - height / 2.0,
        x_min: x_center - width / 2.0,
        y_max: y_center + height / 2.0,
        x_max: x_center + width / 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn ssd_mobilenet_v2_has_1917_anchors_in_head_order() {
        let anchors = AnchorSpec::ssd_mobilenet_v2_300().generate();
        assert_eq!(anchors.len(), 1917);
        // First cell of the 19×19 map: 3 anchors at its centre, scale 0.1 then 0.2 at 2:1 and 1:2.
        let c = 0.5 / 19.0;
        let a = &anchors[..3];
        assert!(
            a.iter()
                .all(|a| close(a.y_center, c) && close(a.x_center, c))
        );
        assert!(close(a[0].height, 0.1) && close(a[0].width, 0.1));
        let s2 = 2f32.sqrt();
        assert!(close(a[1].height, 0.2 / s2) && close(a[1].width, 0.2 * s2));
        assert!(close(a[2].height, 0.2 * s2) && close(a[2].width, 0.2 / s2));
        // The 4th anchor is the next column (x moves, y stays).
        assert!(close(anchors[3].x_center, 1.5 / 19.0) && close(anchors[3].y_center, c));
        // Second layer starts after 19*19*3 = 1083: 10×10 cells, scale 0.35, 6 anchors a cell,
        // the last one at sqrt(0.35 * 0.5) with aspect 1.
        let l1 = &anchors[1083..1089];
        assert!(
            l1.iter()
                .all(|a| close(a.x_center, 0.05) && close(a.y_center, 0.05))
        );
        assert!(close(l1[0].height, 0.35) && close(l1[0].width, 0.35));
        let interp = (0.35f32 * 0.5).sqrt();
        assert!(close(l1[5].height, interp) && close(l1[5].width, interp));
        // The very last anchor: the 1×1 map's centre, interpolated towards scale 1.0.
        let last = anchors[1916];
        assert!(close(last.x_center, 0.5) && close(last.y_center, 0.5));
        assert!(close(last.height, 0.95f32.sqrt()));
    }

    #[test]
    fn zero_encoding_is_the_anchor_and_offsets_scale() {
        let anchor = Anchor {
            y_center: 0.5,
            x_center: 0.25,
            height: 0.2,
            width: 0.4,
        };
        let b = decode_box([0.0; 4], &anchor, &BoxScales::SSD);
        assert!(close(b.y_min, 0.4) && close(b.y_max, 0.6));
        assert!(close(b.x_min, 0.05) && close(b.x_max, 0.45));
        // ty = 10 moves the centre by one anchor height; th = 5 * ln 2 doubles the height.
        let b = decode_box(
            [10.0, -10.0, 5.0 * 2f32.ln(), 0.0],
            &anchor,
            &BoxScales::SSD,
        );
        assert!(close((b.y_min + b.y_max) / 2.0, 0.7), "{b:?}");
        assert!(close((b.x_min + b.x_max) / 2.0, -0.15), "{b:?}");
        assert!(close(b.y_max - b.y_min, 0.4), "{b:?}");
        assert!(close(b.x_max - b.x_min, 0.4), "{b:?}");
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = BoxNorm {
            y_min: 0.0,
            x_min: 0.0,
            y_max: 1.0,
            x_max: 1.0,
        };
        let b = BoxNorm {
            y_min: 0.0,
            x_min: 0.5,
            y_max: 1.0,
            x_max: 1.5,
        };
        assert!(close(a.iou(&b), 0.5 / 1.5));
        assert!(close(a.iou(&a), 1.0));
        let empty = BoxNorm {
            y_min: 0.5,
            x_min: 0.5,
            y_max: 0.5,
            x_max: 0.5,
        };
        assert_eq!(a.iou(&empty), 0.0);
        assert_eq!(empty.iou(&empty), 0.0);
    }
}

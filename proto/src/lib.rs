//! Contracts between the GeminiPainter services: the `painter.v1` gRPC API and `plan.json`.

pub mod plan;

/// Generated `painter.v1` messages, client and server.
#[allow(clippy::all, missing_docs, unreachable_pub, rust_2018_idioms)]
pub mod v1 {
    tonic::include_proto!("painter.v1");

    /// Encoded descriptor set for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("painter_descriptor");
}

impl From<&plan::CanvasPlan> for v1::CanvasPlan {
    fn from(p: &plan::CanvasPlan) -> Self {
        v1::CanvasPlan {
            width_mm: p.canvas.width_mm,
            height_mm: p.canvas.height_mm,
            strokes: p
                .strokes
                .iter()
                .map(|s| v1::Stroke { xy_mm: s.iter().flat_map(|p| [p[0], p[1]]).collect() })
                .collect(),
            home_x_mm: p.home_mm[0],
            home_y_mm: p.home_mm[1],
        }
    }
}

impl v1::CanvasPlan {
    /// Strokes as point lists; a trailing odd coordinate is dropped (validation reports it).
    pub fn stroke_points(&self) -> Vec<Vec<[f64; 2]>> {
        self.strokes
            .iter()
            .map(|s| s.xy_mm.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
            .collect()
    }
}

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
        v1::CanvasPlan::from_points([p.canvas.width_mm, p.canvas.height_mm], p.home_mm, &p.strokes)
    }
}

impl v1::CanvasPlan {
    /// A plan on a `[width, height]` mm canvas from strokes as point lists (the inverse of
    /// [`Self::stroke_points`]).
    pub fn from_points(canvas_mm: [f64; 2], home_mm: [f64; 2], strokes: &[Vec<[f64; 2]>]) -> Self {
        v1::CanvasPlan {
            width_mm: canvas_mm[0],
            height_mm: canvas_mm[1],
            strokes: strokes
                .iter()
                .map(|s| v1::Stroke { xy_mm: s.iter().flat_map(|p| [p[0], p[1]]).collect() })
                .collect(),
            home_x_mm: home_mm[0],
            home_y_mm: home_mm[1],
        }
    }

    /// Strokes as point lists; a trailing odd coordinate is dropped (validation reports it).
    pub fn stroke_points(&self) -> Vec<Vec<[f64; 2]>> {
        self.strokes
            .iter()
            .map(|s| s.xy_mm.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::v1;

    #[test]
    fn a_plan_from_points_gives_its_points_back() {
        let strokes = vec![vec![[1.0, 2.0], [3.5, 4.0]], vec![[5.0, 6.0]]];
        let p = v1::CanvasPlan::from_points([210.0, 297.0], [0.0, 10.0], &strokes);
        assert_eq!((p.width_mm, p.height_mm, p.home_x_mm, p.home_y_mm), (210.0, 297.0, 0.0, 10.0));
        assert_eq!(p.strokes[0].xy_mm, vec![1.0, 2.0, 3.5, 4.0]);
        assert_eq!(p.stroke_points(), strokes);
    }
}

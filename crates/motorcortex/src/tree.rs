//! The controller's parameter tree, indexed by path.

use crate::pb::ParameterInfo;
use crate::value::DataType;
use std::collections::HashMap;

#[derive(Debug, Clone, Default)]
pub struct ParameterTree {
    pub hash: u32,
    params: Vec<ParameterInfo>,
    by_path: HashMap<String, usize>,
}

impl ParameterTree {
    pub fn new(hash: u32, params: Vec<ParameterInfo>) -> Self {
        let by_path = params.iter().enumerate().map(|(i, p)| (p.path.clone(), i)).collect();
        Self { hash, params, by_path }
    }
    pub fn get(&self, path: &str) -> Option<&ParameterInfo> {
        self.by_path.get(path).map(|&i| &self.params[i])
    }
    pub fn contains(&self, path: &str) -> bool {
        self.by_path.contains_key(path)
    }
    pub fn data_type(&self, path: &str) -> Option<DataType> {
        self.get(path).and_then(|p| DataType::from_tag(p.data_type))
    }
    pub fn params(&self) -> &[ParameterInfo] {
        &self.params
    }
    pub fn len(&self) -> usize {
        self.params.len()
    }
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }
    /// Which of `paths` the tree lacks.
    pub fn missing<'a>(&self, paths: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
        paths.into_iter().filter(|p| !self.contains(p)).collect()
    }
}

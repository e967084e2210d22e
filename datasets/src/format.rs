//! The on-disk dataset format: a directory with `data.npz` (D4RL key names, readable by
//! `numpy.load`) and `manifest.json` (provenance, counts, reference scores, sha256 of the data).
//!
//! Writing is atomic (temporary file + rename, manifest last), so an interrupted `collect`
//! never leaves a directory that loads. Loading verifies the checksum, every array's dtype and
//! shape against the manifest, finiteness, and rejects all-zero observation rows (D4RL#65).

use std::fs;
use std::io::{Cursor, Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Version of the directory layout and manifest schema this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;
pub const DATA_FILE: &str = "data.npz";

/// The behaviour generators this build knows and the version of each one's output. A
/// generator's version is bumped whenever the same id, seed and options would give other data,
/// so a directory written by an older generator is refused as stale instead of reused.
///
/// maze2d v2: D4RL's integer-qpos geometry, fly-through "reached" rule and gridcraft's tie
/// order. Locomotion v2: Walker2d-v5 foot friction, fingerprinted policy cache.
pub const GENERATORS: [(&str, u32); 3] = [
    (MAZE2D_GENERATOR, 2),
    (MAZE2D_STITCH_GENERATOR, 1),
    (LOCOMOTION_GENERATOR, 2),
];

/// Name of the maze2d planner-and-controller generator in manifests.
pub const MAZE2D_GENERATOR: &str = "maze2d-waypoint-planner";
/// Name of the maze2d stitch-piece generator (short planner episodes) in manifests.
pub const MAZE2D_STITCH_GENERATOR: &str = "maze2d-stitch-pieces";
/// Name of the locomotion ARS-policy generator in manifests.
pub const LOCOMOTION_GENERATOR: &str = "ars-linear-policy";

/// The current version of a known generator, `None` for any other name.
pub fn generator_version(name: &str) -> Option<u32> {
    GENERATORS
        .iter()
        .find(|(known, _)| *known == name)
        .map(|&(_, version)| version)
}
pub const MANIFEST_FILE: &str = "manifest.json";

/// Errors from reading or writing a dataset; each names the file and the problem.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: invalid manifest: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error(
        "{path}: format version {found} is not supported (this build reads version {supported})"
    )]
    UnsupportedVersion {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
    #[error("{path}: checksum mismatch: manifest says sha256 {expected}, file has {actual} (corrupted or modified; regenerate with `collect`)")]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("{path}: written by generator `{generator}` version {found}, this build's is version {current}: the data is stale; regenerate it with `collect <id> --force`")]
    StaleGenerator {
        path: PathBuf,
        generator: String,
        found: u32,
        current: u32,
    },
    #[error("{path}: not a valid npz archive: {message}")]
    Npz { path: PathBuf, message: String },
    #[error("{path}: array `{key}` is missing")]
    MissingArray { path: PathBuf, key: String },
    #[error("{path}: array `{key}` has dtype {found}, expected {expected}")]
    Dtype {
        path: PathBuf,
        key: String,
        expected: String,
        found: String,
    },
    #[error("{path}: array `{key}` has shape {found:?}, expected {expected:?} from the manifest")]
    Shape {
        path: PathBuf,
        key: String,
        expected: Vec<u64>,
        found: Vec<u64>,
    },
    #[error("{path}: array `{key}` has a non-finite value in row {row}")]
    NonFinite {
        path: PathBuf,
        key: String,
        row: usize,
    },
    #[error(
        "{path}: array `{key}` row {row} is all zeros (a known D4RL corruption); refusing to load"
    )]
    ZeroRow {
        path: PathBuf,
        key: String,
        row: usize,
    },
}

/// How a flat run of transitions is cut into trajectories for training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajectorySplit {
    /// Cut at `terminals` and `timeouts` only: pieces of evaluation-episode length.
    Timeouts,
    /// Also cut where the behaviour policy switched goals: one trajectory per goal pursued,
    /// the split D4RL's maze2d `timeouts` flag (really "goal reached", D4RL#85) gave the paper.
    GoalSwitches,
}

/// Random and expert mean returns on an environment; they define the normalised score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceScores {
    pub random: f64,
    pub expert: f64,
    /// Episodes averaged for each of the two means.
    pub episodes: usize,
    /// Seed of the first reference episode.
    pub seed: u64,
}

impl ReferenceScores {
    /// 100·(R − random)/(expert − random), D4RL's normalisation.
    pub fn normalize(&self, episode_return: f64) -> f64 {
        100.0 * (episode_return - self.random) / (self.expert - self.random)
    }
}

/// The behaviour generator and its parameters, recorded so a dataset can be regenerated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorInfo {
    pub name: String,
    /// Version of the generator's output (see [`GENERATORS`]); 0 in manifests written before
    /// versions were recorded.
    #[serde(default)]
    pub version: u32,
    pub params: serde_json::Value,
}

impl GeneratorInfo {
    /// A known generator at this build's version.
    pub fn current(name: &str, params: serde_json::Value) -> Self {
        Self {
            name: name.to_string(),
            version: generator_version(name).expect("a generator listed in GENERATORS"),
            params,
        }
    }
}

/// How the stored rewards relate to the environment's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardRelabel {
    /// As the environment gave them.
    #[default]
    None,
    /// Decision Transformer's delayed mode: per episode (split at terminals and timeouts) the
    /// last reward is the episode's total and the others are 0.
    Delayed,
}

/// Contents of `manifest.json`. Sealed with the sha256 of its own content
/// ([`Manifest::sealed`]) and refusing fields it does not know, so a damaged manifest (a flipped
/// digit in a reference score would silently rescale every normalised score) is an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format_version: u32,
    /// Dataset id, e.g. `maze2d-umaze-v1`.
    pub dataset: String,
    /// Environment id the data was collected in and is evaluated on.
    pub env_id: String,
    pub generator: GeneratorInfo,
    pub seed: u64,
    pub transitions: usize,
    pub observation_dim: usize,
    pub action_dim: usize,
    /// Trajectories when split at `terminals | timeouts`.
    pub episodes: usize,
    /// Trajectories when also split at goal switches.
    pub goal_segments: usize,
    /// The split the qtbench suite trains on.
    pub trajectory_split: TrajectorySplit,
    pub reference_scores: ReferenceScores,
    /// Relabelling applied to the rewards after collection (absent in older manifests: none).
    #[serde(default)]
    pub reward_relabel: RewardRelabel,
    pub data_file: String,
    pub sha256: String,
    pub created_by: String,
    /// sha256 of the manifest's JSON without this field (absent in manifests written before
    /// manifests were sealed, which load unchecked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manifest_sha256: Option<String>,
}

/// The seal of a manifest's JSON: the sha256 of the value without its `manifest_sha256`. It is
/// taken over the JSON as read, not over the struct it parses into, so an edit the struct would
/// not see (a misspelt key inside the generator, which its defaults then fill) is refused too.
fn manifest_digest(value: &serde_json::Value) -> String {
    let mut unsealed = value.clone();
    if let Some(fields) = unsealed.as_object_mut() {
        fields.remove("manifest_sha256");
    }
    sha256_hex(&serde_json::to_vec(&unsealed).expect("a JSON value serialises"))
}

impl Manifest {
    /// The manifest with the sha256 of its content ([`save`] seals what it writes).
    pub fn sealed(self) -> Self {
        let unsealed = Manifest {
            manifest_sha256: None,
            ..self
        };
        let value = serde_json::to_value(&unsealed).expect("a manifest serialises");
        Manifest {
            manifest_sha256: Some(manifest_digest(&value)),
            ..unsealed
        }
    }

    /// Whether the manifest's JSON `value` matches its seal; an unsealed (older) manifest
    /// passes.
    pub fn matches_seal(value: &serde_json::Value) -> bool {
        match value.get("manifest_sha256") {
            None => true,
            Some(sealed) => sealed.as_str() == Some(manifest_digest(value).as_str()),
        }
    }
}

/// Transitions in D4RL's flat layout; row `t` of every array belongs to transition `t`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transitions {
    pub observation_dim: usize,
    pub action_dim: usize,
    /// `[N × observation_dim]`, row-major.
    pub observations: Vec<f32>,
    /// `[N × action_dim]`, row-major.
    pub actions: Vec<f32>,
    /// `[N]`, reward of the post-step state.
    pub rewards: Vec<f32>,
    /// `[N × observation_dim]`.
    pub next_observations: Vec<f32>,
    /// `[N]`: the environment terminated after this transition.
    pub terminals: Vec<bool>,
    /// `[N]`: the episode time limit (or the end of the data) cut the run after this transition.
    pub timeouts: Vec<bool>,
    /// `[N]`: the behaviour policy took a new goal after this transition (maze2d).
    pub goal_switches: Vec<bool>,
    /// `[N × 2]` the goal the behaviour policy was driving to (maze2d, D4RL's `infos/goal`);
    /// empty for tasks without goals, and then not written.
    pub goals: Vec<f32>,
}

impl Transitions {
    pub fn new(observation_dim: usize, action_dim: usize) -> Self {
        Self {
            observation_dim,
            action_dim,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn observation(&self, t: usize) -> &[f32] {
        &self.observations[t * self.observation_dim..(t + 1) * self.observation_dim]
    }

    pub fn next_observation(&self, t: usize) -> &[f32] {
        &self.next_observations[t * self.observation_dim..(t + 1) * self.observation_dim]
    }

    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * self.action_dim..(t + 1) * self.action_dim]
    }

    /// Index ranges of the trajectories under `split`; the last one ends with the data.
    pub fn trajectories(&self, split: TrajectorySplit) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for t in 0..self.len() {
            let cut = self.terminals[t]
                || self.timeouts[t]
                || (split == TrajectorySplit::GoalSwitches
                    && self.goal_switches.get(t).copied().unwrap_or(false));
            if cut || t + 1 == self.len() {
                out.push(start..t + 1);
                start = t + 1;
            }
        }
        out
    }
}

/// A loaded, verified dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub manifest: Manifest,
    pub transitions: Transitions,
    pub dir: PathBuf,
}

impl Dataset {
    /// Trajectories under the split the manifest names.
    pub fn trajectories(&self) -> Vec<Range<usize>> {
        self.transitions
            .trajectories(self.manifest.trajectory_split)
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Hex sha256 of a byte slice.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn npy_bytes<T: npyz::AutoSerialize + Copy>(shape: &[u64], data: &[T]) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::with_capacity(128 + std::mem::size_of_val(data));
    let mut writer = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut bytes)
        .begin_nd()?;
    writer.extend(data.iter().copied())?;
    writer.finish()?;
    Ok(bytes)
}

/// Serialises transitions as an uncompressed npz archive with fixed timestamps, so the same
/// data always gives the same bytes.
pub fn encode_npz(data: &Transitions) -> std::io::Result<Vec<u8>> {
    let n = data.len() as u64;
    let (od, ad) = (data.observation_dim as u64, data.action_dim as u64);
    let mut arrays: Vec<(&str, Vec<u8>)> = vec![
        ("observations", npy_bytes(&[n, od], &data.observations)?),
        ("actions", npy_bytes(&[n, ad], &data.actions)?),
        ("rewards", npy_bytes(&[n], &data.rewards)?),
        (
            "next_observations",
            npy_bytes(&[n, od], &data.next_observations)?,
        ),
        ("terminals", npy_bytes(&[n], &data.terminals)?),
        ("timeouts", npy_bytes(&[n], &data.timeouts)?),
        ("goal_switches", npy_bytes(&[n], &data.goal_switches)?),
    ];
    if !data.goals.is_empty() {
        arrays.push(("infos/goal", npy_bytes(&[n, 2], &data.goals)?));
    }
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .last_modified_time(zip::DateTime::default())
        .large_file(false);
    for (key, bytes) in arrays {
        zip.start_file(format!("{key}.npy"), options)
            .map_err(std::io::Error::other)?;
        zip.write_all(&bytes)?;
    }
    Ok(zip.finish().map_err(std::io::Error::other)?.into_inner())
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so a
/// reader sees the old file or the whole new one. The temporary name is unique
/// (`.<name>.<random>.partial`): writers racing on one path (two `train` processes caching the
/// same relabelled returns) cannot mix their bytes.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let dir = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".partial");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // A plain file's usual mode, not tempfile's private 0600.
        builder.permissions(fs::Permissions::from_mode(0o644));
    }
    let mut file = builder.tempfile_in(dir).map_err(io_err(dir))?;
    file.write_all(bytes).map_err(io_err(file.path()))?;
    file.as_file().sync_all().map_err(io_err(path))?;
    file.persist(path).map_err(|e| io_err(path)(e.error))?;
    Ok(())
}

/// Writes a dataset directory: `data.npz` first, then `manifest.json` carrying its sha256.
/// `manifest.sha256`, `transitions` and `data_file` are filled in here.
pub fn save(
    dir: &Path,
    mut manifest: Manifest,
    data: &Transitions,
) -> Result<Dataset, DatasetError> {
    fs::create_dir_all(dir).map_err(io_err(dir))?;
    let data_path = dir.join(DATA_FILE);
    let bytes = encode_npz(data).map_err(io_err(&data_path))?;
    manifest.sha256 = sha256_hex(&bytes);
    manifest.transitions = data.len();
    manifest.data_file = DATA_FILE.to_string();
    let manifest = manifest.sealed();
    // A stale manifest must not vouch for new data while it is being written.
    let manifest_path = dir.join(MANIFEST_FILE);
    if manifest_path.exists() {
        fs::remove_file(&manifest_path).map_err(io_err(&manifest_path))?;
    }
    write_atomic(&data_path, &bytes)?;
    let mut json = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
    json.push('\n');
    write_atomic(&manifest_path, json.as_bytes())?;
    Ok(Dataset {
        manifest,
        transitions: data.clone(),
        dir: dir.to_path_buf(),
    })
}

/// Reads and validates only the manifest of a dataset directory.
pub fn load_manifest(dir: &Path) -> Result<Manifest, DatasetError> {
    let path = dir.join(MANIFEST_FILE);
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| DatasetError::Manifest {
            path: path.clone(),
            message: e.to_string(),
        })?;
    let found = value
        .get("format_version")
        .and_then(|v| v.as_u64())
        .ok_or_else(|| DatasetError::Manifest {
            path: path.clone(),
            message: "missing `format_version`".into(),
        })? as u32;
    if found != FORMAT_VERSION {
        return Err(DatasetError::UnsupportedVersion {
            path,
            found,
            supported: FORMAT_VERSION,
        });
    }
    let sealed = Manifest::matches_seal(&value);
    let manifest: Manifest = serde_json::from_value(value).map_err(|e| DatasetError::Manifest {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if !sealed {
        return Err(DatasetError::Manifest {
            path,
            message: "the manifest does not match its sha256 (damaged or edited; \
                      regenerate the dataset with `collect <id> --force`)"
                .into(),
        });
    }
    let generator = &manifest.generator;
    match generator_version(&generator.name) {
        Some(current) if current != generator.version => Err(DatasetError::StaleGenerator {
            path,
            generator: generator.name.clone(),
            found: generator.version,
            current,
        }),
        _ => Ok(manifest),
    }
}

struct NpzReader<'a> {
    path: &'a Path,
    archive: zip::ZipArchive<Cursor<&'a [u8]>>,
}

impl<'a> NpzReader<'a> {
    fn new(path: &'a Path, bytes: &'a [u8]) -> Result<Self, DatasetError> {
        let archive = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| DatasetError::Npz {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self { path, archive })
    }

    /// Reads array `key`, checking its dtype (by numpy descriptor) and shape.
    fn array<T: npyz::Deserialize + npyz::AutoSerialize>(
        &mut self,
        key: &str,
        shape: &[u64],
    ) -> Result<Vec<T>, DatasetError> {
        let path = self.path;
        let npz_err = |message: String| DatasetError::Npz {
            path: path.to_path_buf(),
            message,
        };
        let mut entry = match self.archive.by_name(&format!("{key}.npy")) {
            Ok(entry) => entry,
            Err(zip::result::ZipError::FileNotFound) => {
                return Err(DatasetError::MissingArray {
                    path: path.to_path_buf(),
                    key: key.to_string(),
                })
            }
            Err(e) => return Err(npz_err(format!("`{key}`: {e}"))),
        };
        let mut bytes = Vec::with_capacity(entry.size() as usize);
        let read = entry.read_to_end(&mut bytes);
        drop(entry);
        read.map_err(|e| npz_err(format!("`{key}`: {e}")))?;
        let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| npz_err(format!("`{key}`: {e}")))?;
        let expected_dtype = T::default_dtype();
        if npy.dtype() != expected_dtype {
            return Err(DatasetError::Dtype {
                path: path.to_path_buf(),
                key: key.to_string(),
                expected: expected_dtype.descr(),
                found: npy.dtype().descr(),
            });
        }
        if npy.shape() != shape {
            return Err(DatasetError::Shape {
                path: path.to_path_buf(),
                key: key.to_string(),
                expected: shape.to_vec(),
                found: npy.shape().to_vec(),
            });
        }
        npy.into_vec::<T>()
            .map_err(|e| npz_err(format!("`{key}`: {e}")))
    }
}

fn check_rows(
    path: &Path,
    key: &str,
    data: &[f32],
    width: usize,
    reject_zero: bool,
) -> Result<(), DatasetError> {
    for (row, values) in data.chunks(width.max(1)).enumerate() {
        if values.iter().any(|v| !v.is_finite()) {
            return Err(DatasetError::NonFinite {
                path: path.to_path_buf(),
                key: key.to_string(),
                row,
            });
        }
        if reject_zero && values.iter().all(|&v| v == 0.0) {
            return Err(DatasetError::ZeroRow {
                path: path.to_path_buf(),
                key: key.to_string(),
                row,
            });
        }
    }
    Ok(())
}

/// Loads and verifies a dataset directory.
pub fn load(dir: &Path) -> Result<Dataset, DatasetError> {
    let manifest = load_manifest(dir)?;
    let path = dir.join(&manifest.data_file);
    let bytes = fs::read(&path).map_err(io_err(&path))?;
    let actual = sha256_hex(&bytes);
    if actual != manifest.sha256 {
        return Err(DatasetError::Checksum {
            path,
            expected: manifest.sha256.clone(),
            actual,
        });
    }
    let n = manifest.transitions as u64;
    let (od, ad) = (manifest.observation_dim as u64, manifest.action_dim as u64);
    let mut npz = NpzReader::new(&path, &bytes)?;
    let data = Transitions {
        observation_dim: manifest.observation_dim,
        action_dim: manifest.action_dim,
        observations: npz.array("observations", &[n, od])?,
        actions: npz.array("actions", &[n, ad])?,
        rewards: npz.array("rewards", &[n])?,
        next_observations: npz.array("next_observations", &[n, od])?,
        terminals: npz.array("terminals", &[n])?,
        timeouts: npz.array("timeouts", &[n])?,
        goal_switches: npz.array("goal_switches", &[n])?,
        goals: match npz.array("infos/goal", &[n, 2]) {
            Err(DatasetError::MissingArray { .. }) => Vec::new(),
            other => other?,
        },
    };
    check_rows(
        &path,
        "observations",
        &data.observations,
        data.observation_dim,
        true,
    )?;
    check_rows(
        &path,
        "next_observations",
        &data.next_observations,
        data.observation_dim,
        true,
    )?;
    check_rows(&path, "actions", &data.actions, data.action_dim, false)?;
    check_rows(&path, "rewards", &data.rewards, 1, false)?;
    check_rows(&path, "infos/goal", &data.goals, 2, false)?;
    Ok(Dataset {
        manifest,
        transitions: data,
        dir: dir.to_path_buf(),
    })
}

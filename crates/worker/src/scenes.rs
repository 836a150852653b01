//! The scene cache. A bundle is fetched once per content hash and a scene built once per
//! (hash, overrides); concurrent units of a new scene wait for the one fetch and build.

use crate::metrics::Metrics;
use rackfocus_bundle::SceneBundleExt;
use rackfocus_core::Scene;
use rackfocus_proto::access::FarmClient;
use rackfocus_proto::v1::{self, SceneBundle};
use rackfocus_proto::Assembler;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use tokio::sync::OnceCell;

type Key = (String, [Option<u64>; 8], Option<(u64, u64, String)>);

/// A scene that could not be loaded: the worker reports the message, it is not retried.
pub type Loaded = Result<Arc<Scene>, String>;

/// Built scenes by key, and the keys in the order they arrived (for eviction).
type Built = (HashMap<Key, Arc<OnceCell<Loaded>>>, VecDeque<Key>);

#[derive(Default)]
pub struct Scenes {
    limit: usize,
    bundles: Mutex<HashMap<String, Arc<OnceCell<Arc<SceneBundle>>>>>,
    built: Mutex<Built>,
    metrics: Arc<Metrics>,
}

fn key(hash: &str, o: &v1::Overrides) -> Key {
    (
        hash.to_string(),
        [
            o.width.map(u64::from),
            o.height.map(u64::from),
            o.spp.map(u64::from),
            o.seed,
            o.frames.map(u64::from),
            o.noise_threshold.map(f64::to_bits),
            o.min_spp.map(u64::from),
            o.spectral.map(u64::from),
        ],
        o.focus_from
            .zip(o.focus_to)
            .map(|(a, b)| (a.to_bits(), b.to_bits(), o.ease.clone())),
    )
}

impl Scenes {
    pub fn new(limit: usize, metrics: Arc<Metrics>) -> Self {
        Scenes {
            limit: limit.max(1),
            metrics,
            ..Default::default()
        }
    }

    /// The scene of a unit. `Err(Status)` is a transport failure worth retrying later;
    /// `Ok(Err(message))` is a scene that does not load.
    pub async fn get(
        &self,
        client: &FarmClient,
        hash: &str,
        token: &str,
        ov: &v1::Overrides,
    ) -> Result<Loaded, tonic::Status> {
        let k = key(hash, ov);
        let cell = {
            let mut g = self.built.lock().unwrap_or_else(|e| e.into_inner());
            let (map, order) = &mut *g;
            if !map.contains_key(&k) {
                order.push_back(k.clone());
                while order.len() > self.limit {
                    if let Some(old) = order.pop_front() {
                        map.remove(&old);
                    }
                }
            }
            map.entry(k).or_default().clone()
        };
        cell.get_or_try_init(|| async {
            let bundle = self.bundle(client, hash, token).await?;
            let core_ov = rackfocus_bundle::overrides_from_wire(ov);
            let built = tokio::task::spawn_blocking(move || {
                bundle
                    .load(&core_ov)
                    .map(|(s, _)| Arc::new(s))
                    .map_err(|e| e.to_string())
            })
            .await
            .map_err(|e| tonic::Status::internal(e.to_string()))?;
            self.metrics.scenes_built.fetch_add(1, Ordering::Relaxed);
            Ok(built)
        })
        .await
        .cloned()
    }

    async fn bundle(
        &self,
        client: &FarmClient,
        hash: &str,
        token: &str,
    ) -> Result<Arc<SceneBundle>, tonic::Status> {
        let cell = {
            let mut map = self.bundles.lock().unwrap_or_else(|e| e.into_inner());
            if !map.contains_key(hash) && map.len() >= self.limit {
                // Bounded: a bundle evicted here is fetched again if it is needed again.
                map.clear();
            }
            map.entry(hash.to_string()).or_default().clone()
        };
        cell.get_or_try_init(|| async {
            let mut stream = client
                .clone()
                .fetch_scene(v1::FetchSceneRequest {
                    scene_hash: hash.to_string(),
                    session_token: token.to_string(),
                })
                .await?
                .into_inner();
            let mut asm = Assembler::new(format!("scene {hash}"), u64::MAX);
            while let Some(c) = stream.message().await? {
                asm.push(&c)
                    .map_err(|e| tonic::Status::data_loss(e.to_string()))?;
            }
            let bytes = asm
                .finish()
                .map_err(|e| tonic::Status::data_loss(e.to_string()))?;
            // The coordinator is a remote peer: the bytes must be the ones the hash names.
            let got = rackfocus_proto::hash_hex(&bytes);
            if got != hash {
                return Err(tonic::Status::data_loss(format!(
                    "scene {hash}: the coordinator sent bytes whose hash is {got}"
                )));
            }
            if rackfocus_proto::hash_hex(&bytes) != hash {
                return Err(tonic::Status::data_loss(format!(
                    "scene {hash}: the bytes received do not have that hash"
                )));
            }
            let b: SceneBundle = prost::Message::decode(bytes.as_slice())
                .map_err(|e| tonic::Status::data_loss(format!("scene {hash}: {e}")))?;
            self.metrics.scenes_fetched.fetch_add(1, Ordering::Relaxed);
            Ok(Arc::new(b))
        })
        .await
        .cloned()
    }
}

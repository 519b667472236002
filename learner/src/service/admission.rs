//! Who and what the service admits: actors' registrations (with the shm
//! same-host check), and the edge validation of every chunk from either
//! data plane before it reaches the training queue, with the refusal
//! counters of the status (see the service's module docs).

use std::time::Instant;

use eeac_common::rollout::TrajectoryChunk;
use eeac_proto::v1;
use tonic::Status;

use super::{ActorEntry, MAX_MESSAGE_BYTES, Shared, State};
use crate::ppo::{Misfit, misfit};

impl Shared {
    /// `Register`: checks an actor's hello (the run still training, the shm
    /// same-host check and actor limit, a sane env count, a free id) and
    /// records it; returns its assignment.
    pub(super) fn register(&self, hello: v1::ActorHello) -> std::result::Result<v1::Assignment, Status> {
        if matches!(self.state().phase, "stopping" | "finished") {
            return Err(Status::out_of_range("training has finished"));
        }
        let transport = v1::Transport::try_from(hello.transport).unwrap_or(v1::Transport::Unspecified);
        let shm = if transport == v1::Transport::Shm {
            let plane = self.shm.as_ref().map_err(|why| {
                Status::failed_precondition(format!(
                    "this learner has no shared-memory data plane ({why}); use --transport grpc"
                ))
            })?;
            let ours = self.host_key.as_deref().unwrap_or("no host identity");
            if self.host_key.as_deref() != Some(hello.host_key.as_str()) || hello.host_key.is_empty() {
                return Err(Status::failed_precondition(format!(
                    "actor host `{}` ({}) is not the learner's host ({ours}): shared memory works only on the \
                     learner's host; use --transport grpc",
                    hello.host,
                    if hello.host_key.is_empty() { "no host identity" } else { &hello.host_key },
                )));
            }
            // The actor taking its id back does not count against the limit.
            if self.state().connected_shm_actors(hello.requested_id) >= eeac_shm::MAX_ACTORS {
                return Err(Status::resource_exhausted(format!(
                    "this learner serves at most {} shm actors; use --transport grpc for more",
                    eeac_shm::MAX_ACTORS
                )));
            }
            let names = plane.names();
            Some(v1::ShmServices { trajectories: names.trajectories.clone(), parameters: names.parameters.clone() })
        } else {
            None
        };
        let num_envs = if hello.num_envs == 0 { self.config.run.envs_per_actor } else { hello.num_envs as usize };
        if num_envs > 1 << 16 {
            return Err(Status::invalid_argument(format!("num_envs {num_envs} is too large")));
        }
        let mut s = self.state();
        let free = |s: &State, id: u32| s.actors.get(&id).is_none_or(|a| !a.connected);
        let id = match hello.requested_id {
            Some(id) if free(&s, id) => id,
            Some(id) => return Err(Status::already_exists(format!("actor id {id} is held by a connected actor"))),
            None => (0..).find(|id| free(&s, *id)).expect("some id is free"),
        };
        let previous_steps = s.actors.get(&id).map_or(0, |a| a.steps);
        s.actors.insert(
            id,
            ActorEntry {
                host: hello.host,
                transport: if shm.is_some() { v1::Transport::Shm } else { v1::Transport::Grpc } as i32,
                num_envs,
                steps: previous_steps,
                lag: 0,
                last_seen: Instant::now(),
                connected: true,
                participating: true,
                registered: Instant::now(),
                shm_seen: false,
            },
        );
        tracing::info!("actor {id} registered ({num_envs} envs, {})", if shm.is_some() { "shm" } else { "grpc" });
        Ok(v1::Assignment {
            actor_id: id,
            run_id: self.run_id.clone(),
            config_toml: self.config_toml.clone(),
            run_seed: self.config.run.seed,
            policy_version: s.version,
            num_envs: num_envs as u32,
            shm,
        })
    }

    pub(super) fn reject(&self, kind: &'static str, message: String) -> Status {
        *self.state().rejected.entry(kind).or_insert(0) += 1;
        Status::invalid_argument(message)
    }

    /// Edge validation of one gRPC chunk (see the service's module docs).
    pub(super) fn admit(&self, m: v1::TrajectoryChunk) -> std::result::Result<TrajectoryChunk, Status> {
        // Unknown senders are refused before their message is decoded.
        self.registered_envs(m.actor_id)?;
        let chunk = TrajectoryChunk::try_from(m).map_err(|e| self.reject(e.kind, e.to_string()))?;
        self.admit_chunk(chunk)
    }

    /// The env count `actor` registered, or the refusal of an unknown one.
    fn registered_envs(&self, actor: u32) -> std::result::Result<usize, Status> {
        // Take the value out first: the guard must be gone before `reject`
        // locks the state again.
        let envs = self.state().actors.get(&actor).map(|a| a.num_envs);
        envs.ok_or_else(|| self.reject("unknown_actor", format!("unknown actor id {actor}: register first")))
    }

    /// The checks of a decoded chunk from any data plane, and the status
    /// counters of an accepted one.
    pub(super) fn admit_chunk(&self, chunk: TrajectoryChunk) -> std::result::Result<TrajectoryChunk, Status> {
        let actor = chunk.actor_id;
        let envs = self.registered_envs(actor)?;
        if chunk.num_envs != envs {
            return Err(
                self.reject("bad_shape", format!("chunk of {} envs; actor {actor} registered {envs}", chunk.num_envs))
            );
        }
        let current = self.state().version;
        match misfit(&chunk, &self.config, current) {
            Some(
                m
                @ (Misfit::Steps { .. } | Misfit::ObsDim { .. } | Misfit::StateWidth { .. } | Misfit::Segments { .. }),
            ) => {
                return Err(self.reject("bad_shape", m.to_string()));
            }
            Some(m @ Misfit::FutureVersion { .. }) => return Err(self.reject("future_version", m.to_string())),
            None => {}
        }
        let mut s = self.state();
        s.collected_steps += chunk.steps() as u64;
        if let Some(a) = s.actors.get_mut(&actor) {
            a.steps += chunk.steps() as u64;
            a.lag = current - chunk.policy_version;
            a.last_seen = Instant::now();
            // Connected is not set here: a gRPC actor is connected while its
            // parameter stream is open, an shm actor while its node is
            // attached. A chunk still in flight from a killed actor must not
            // bring it back (and keep its restarted successor from taking
            // its id).
            a.participating = true;
        }
        Ok(chunk)
    }

    /// The checks of an shm chunk's header, before its payload is copied:
    /// an actor registered for shm, its env count, the run's step count and
    /// the message size limit.
    pub(super) fn admit_shm_header(&self, h: &eeac_shm::ChunkHeader) -> std::result::Result<(), Status> {
        let actor = h.actor_id;
        let entry = self.state().actors.get(&actor).map(|a| (a.is_shm(), a.num_envs));
        match entry {
            Some((false, _)) => {
                Err(self.reject("unknown_actor", format!("actor {actor} is not registered for shared memory")))
            }
            None => Err(self.reject("unknown_actor", format!("unknown actor id {actor}: register first"))),
            Some((_, envs)) if h.num_envs as usize != envs => {
                Err(self.reject("bad_shape", format!("chunk of {} envs; actor {actor} registered {envs}", h.num_envs)))
            }
            Some(_) if h.num_steps as usize != self.config.ppo.num_steps => Err(self.reject(
                "bad_shape",
                format!("chunk of {} steps; the run has {}", h.num_steps, self.config.ppo.num_steps),
            )),
            Some(_) if h.payload_words().is_none_or(|w| w.saturating_mul(4) > MAX_MESSAGE_BYTES) => {
                Err(self.reject("oversized", format!("chunk from actor {actor} exceeds {MAX_MESSAGE_BYTES} bytes")))
            }
            Some(_) => Ok(()),
        }
    }
}

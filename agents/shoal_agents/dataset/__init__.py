"""Expert datasets from the analytic controllers.

``generate(controller, episodes, seed, out)`` writes, atomically (into a temporary folder
beside ``out``, renamed at the end; nothing is left behind if it fails or is interrupted, and
the next run removes what a SIGKILL leaves):

- ``out/multiagent/``: Shoal's own multi-agent format, loadable with numpy alone —
  ``metadata.json`` (with the ``recipe``: exploration noise, observation version, controller
  state) and ``episode_XXXX.npz`` with ``observations`` (T+1, L, D) float32, ``actions``
  (T, L, A) float32 in the environment's normalised action space, what the followers flew,
  ``expert_actions`` (T, L, A) float32, the expert's clean action in each recorded state (the
  label behaviour cloning fits; the same as ``actions`` without noise),
  ``final_expert_action`` (L, A) the expert's action in the last state, ``commands``
  (T, L, A) the applied command in physical units (N, N·m), ``rewards`` (T, L),
  ``terminations`` and ``truncations`` (T,), ``seed`` () and ``world_seed`` (); L = the
  followers, in vehicle order;
- ``out/minari/`` (``adaptive_smc`` only): a Minari dataset of the single-follower Gymnasium
  view (``shoal/Formation-v1``, or the bench task's id with ``Recipe.task``; its agent is
  follower_0): episode i *is* multi-agent episode i's follower_0 — its observations, actions,
  rewards and episode ends, with the same seed — loadable offline with
  ``MINARI_DATASETS_PATH=out/minari`` and ``minari.load_dataset(id, download=False)``, or with
  ``load_minari(out)``. Its id names the scenario or task (``minari_view.minari_id``:
  ``shoal/ocean-adaptive-smc-v1``, ``shoal/bench-ocean-v2-adaptive-smc-v1``); its recorded
  environment spec carries the scenario's episode length and the environment's settings, so
  ``recover_environment()`` flies the recorded episodes again.
Episodes are generated in parallel processes. Episode i has environment seed ``seed + i``: it
is the episode that ``shoal.formation_v1.parallel_env().reset(seed=seed + i)`` (every
follower) and ``gymnasium.make("shoal/Formation-v1").reset(seed=seed + i)`` (follower_0) fly,
on the world seed those environments derive from it (``episode_seed``).

Robustness (what a killed or failing run leaves behind):

- *Completion marker.* ``out/multiagent/manifest.json`` (every file of the multi-agent format
  with its size) is written last, through a temporary file and ``os.replace``, and the folder
  is then renamed into place. ``load`` refuses a folder without it, a folder whose files do not
  match it, and any ``.<name>.partial-<pid>-*`` folder, with a ``ValueError`` naming the path.
- *Signals.* While ``generate`` runs in the main thread, SIGINT and SIGTERM (if at their default
  dispositions) raise ``Interrupted`` (a ``KeyboardInterrupt`` carrying the signal number): the
  workers are killed, the partial folder is removed and the exception propagates; the CLI exits
  with 128 + the signal number (130, 143) and one line on stderr. The handler itself only
  records the signal; ``Interrupted`` is raised where the parent waits for a worker, or at a
  checkpoint between the writes, never inside library code (raised inside ``zipfile`` it turned
  into a ``ValueError``), so a file being written is finished first. While the pool starts its
  worker processes the signal is also held back until they are all started (and so killed): a
  worker started but not yet handed its start-up data would otherwise outlive the run and print
  a traceback.
- *Workers die with their parent.* Each (spawned) worker starts with SIGINT and SIGTERM blocked
  (as CPython's resource tracker is started), then ignores SIGINT — the parent alone handles
  Ctrl-C, even one sent while the worker is still importing — and runs a daemon thread blocked
  on ``multiprocessing.parent_process()``'s sentinel, a pipe that the kernel closes whenever the
  parent exits, SIGKILL included; the thread then ``os._exit``s the worker. Portable, no polling
  and, unlike Linux's ``PR_SET_PDEATHSIG``, not tied to the thread that started the worker.
- *Small results.* Each worker hands its episode's arrays over in an uncompressed file in the
  partial folder and sends back nothing else; the parent compresses and writes the episode's
  file. A worker killed while sending a large result would leave half a message in the pool's
  result pipe, on which the pool's manager thread blocks for ever, and the parent's shutdown
  with it (seen once in 28 SIGTERMs when the arrays went through the pipe).
- *Leftovers.* A SIGKILLed run leaves its partial folder (it never loads). The next run for the
  same target removes every ``.<name>.partial-<pid>-*`` folder whose process ``<pid>`` is no
  longer running on this machine, and reports the others (``"stale"`` in the result).
- *I/O errors.* Any ``OSError`` (read-only or missing permissions, a parent that is a file, a
  full disk, …) is raised as ``DatasetWriteError``, an ``OSError`` whose message is one line
  naming the target and the OS reason; nothing is left behind.

The modules, floor by floor (each imports only those on the floors below it):
``episodes`` (one expert episode, ``episode_seed``), ``store`` (the files, the manifest and its
checksums, ``load``) and ``signals`` (SIGINT/SIGTERM as ``Interrupted`` at safe points);
``workers`` (the process pool) and ``minari_view``;
``local`` (``generate``, and what closes a dataset for both backends); ``ray_backend``
(``generate_ray``). This package re-exports their public names.
"""

from __future__ import annotations

from shoal_agents.dataset.episodes import Recipe, episode, episode_seed
from shoal_agents.dataset.local import generate
from shoal_agents.dataset.minari_view import load_minari
from shoal_agents.dataset.ray_backend import (
    PROGRESS,
    PROGRESS_FORMAT,
    generate_ray,
    scenario_on_node,
    scenario_ref,
)
from shoal_agents.dataset.signals import Interrupted
from shoal_agents.dataset.store import (
    FORMAT,
    MANIFEST,
    MAX_EPISODES,
    PARTIAL,
    DatasetWriteError,
    load,
)
from shoal_agents.dataset.workers import WorkerDiedError

__all__ = [
    "FORMAT",
    "MANIFEST",
    "MAX_EPISODES",
    "PARTIAL",
    "PROGRESS",
    "PROGRESS_FORMAT",
    "DatasetWriteError",
    "Interrupted",
    "Recipe",
    "WorkerDiedError",
    "episode",
    "episode_seed",
    "generate",
    "generate_ray",
    "load",
    "load_minari",
    "scenario_on_node",
    "scenario_ref",
]

#!/usr/bin/env bash
# The recipe search of benchmarks/RECIPE_SEARCH.md: one lever at a time against recipe=fast TD3fG on
# halfcheetah, 2 vmapped seeds per variant (the same seeds everywhere), 50k env steps unless the
# variant says otherwise. Learning is measured per env step here (bitwise the same on any load);
# minutes come from benchmarks/recipe_search.py's quiet timing of each variant's training program,
# so a loaded machine during the search does not bias the comparison.
# Resumable: rerun the same command and each variant continues from its last checkpoint; finished
# variants are skipped. Each finished variant's config and metrics are copied into
# benchmarks/recipe_search/<variant>/, which is what the report reads (committed, so the results
# survive a new machine).
# Usage: bash benchmarks/recipe_search.sh [VARIANT...]   (default: every variant, in the order below)
#        bash benchmarks/recipe_search.sh --keys       (each variant's keys, written out; runs nothing)
set -u
# bash reads a script while it runs it: editing this file (to add a variant) during a search broke the
# search in progress (2026-12-24, a syntax error mid-loop). So the search runs a private copy of it.
if [ -z "${RECIPE_SEARCH_ROOT-}" ]; then
  root=$(cd "$(dirname "$0")/.." && pwd)
  copy=$(mktemp "${TMPDIR:-/tmp}/recipe_search.XXXXXX.sh")
  cp "$root/benchmarks/recipe_search.sh" "$copy"
  RECIPE_SEARCH_ROOT=$root exec bash "$copy" "$@"
fi
trap 'rm -f "$0"' EXIT
cd "$RECIPE_SEARCH_ROOT"
py=${PYTHON:-.venv/bin/python}
runs=runs/recipe_search
store=benchmarks/recipe_search
# normalize_obs=false and Adam 3e-4: the baseline is recipe=fast as it was when the search began
# (ae7eb28); the recipe has since taken normalize_obs=true and Adam 1e-3 from this search, which
# the variants below set where they use them.
common="env=halfcheetah recipe=fast method=td3fg seeds=2 total_steps=50000 eval_every=5000 eval_episodes=5 checkpoint_every=10000 normalize_obs=false actor_lr=3e-4 critic_lr=3e-4 quiet=true"

# Key groups the later variants share (expanded in place: each variant's keys file records them written out).
# rejax's TD3 settings: i.i.d. Gaussian exploration (OU with theta = dt = 1 is sigma N(0,1)) kept for
# the whole run, target noise 0.2 clipped at 0.5, at Adam 3e-4 on raw observations.
gauss() { echo "ou_theta=1 ou_dt=1 ou_sigma=$1 explore_noise_clip=2 T1=1e9 target_noise=0.2 target_noise_clip=0.5"; }
rejax_rate="normalize_obs=false actor_lr=3e-4 critic_lr=3e-4"
long="total_steps=100000 checkpoint_every=20000"
crossq="batchrenorm=true adam_b1=0.5 policy_delay=3 normalize_obs=false actor_lr=1e-3 critic_lr=1e-3"

declare -A variant=(
  [base]=""
  [norm]="normalize_obs=true"
  [lr1e-3]="actor_lr=1e-3 critic_lr=1e-3"
  [envs10]="num_envs=10"
  [td3]="method=td3"
  [c_bc30]="c_bc=30"
  [c_bc_sweep]="SWEEP c_bc=10,30"
  [envs20_utd0.25]="num_envs=20 updates_per_step=0.25 $long"
  [batch128]="batch_size=128"
  [norm_lr1e-3]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3"
  # Levers on top of normalize_obs=true, the first lever that helped (coordinate ascent from there)
  [norm_envs20_utd0.25]="normalize_obs=true num_envs=20 updates_per_step=0.25 $long"
  [norm_c_bc30]="normalize_obs=true c_bc=30"
  [norm_td3]="normalize_obs=true method=td3"
  # The two levers that helped, together; and TD3 itself at that recipe
  [norm_lr1e-3_envs20_utd0.25]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 num_envs=20 updates_per_step=0.25 $long"
  [norm_lr1e-3_td3]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 method=td3"
  # run on 2026-12-17 as "norm_c_bc30" after recipe=fast had taken Adam 1e-3, so at 1e-3: named for what it ran
  [norm_lr1e-3_c_bc30]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 c_bc=30"
  # The rows on walker2d and ant up to walker2d_lr3e-4 ran at recipe=fast's common values, before fast
  # took per-env values there (2026-12-18): the unfinished ones name fast's common exploration and
  # target noise (the paper's OU, T1 = 0.8 of the run) so that they still run what they say;
  # ant_fast_c_bc_sweep ran before, and its stored config.json records what it ran.
  # ant, where recipe=fast at the paper's c_bc=3 ends far below its generator
  # (experiments/results/main_command_ant_fast.md): recipe=fast as it is now, c_bc 3 against 30
  [ant_fast_c_bc_sweep]="SWEEP env=ant normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 $long c_bc=3,30"
  # two questions about that run, one row each: does a BC weight ten times larger again (c_bc=300,
  # BC all but alone until the weight decays) hold the actor on its generator's return, and is it
  # the rate (Adam 3e-4, recipe=fast's before 0580643) that takes ant's actor away from it
  [ant_fast_c_bc300]="env=ant normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 $long c_bc=300 ou_theta=0.15 ou_dt=0.01 ou_sigma=0.2 explore_noise_clip=0.6 T1=80000 target_noise=0.3 target_noise_clip=0.3"
  [ant_lr3e-4_c_bc30]="env=ant normalize_obs=true actor_lr=3e-4 critic_lr=3e-4 $long c_bc=30 ou_theta=0.15 ou_dt=0.01 ou_sigma=0.2 explore_noise_clip=0.6 T1=80000 target_noise=0.3 target_noise_clip=0.3"
  # walker2d, where recipe=fast ends near its generator (272) and Brax's SAC passes 3,000 in the same
  # 100k steps (TIME_TO_RETURN.md): the same rate question there, at the paper's c_bc
  [walker2d_lr3e-4]="env=walker2d normalize_obs=true actor_lr=3e-4 critic_lr=3e-4 $long ou_theta=0.15 ou_dt=0.01 ou_sigma=0.2 explore_noise_clip=0.6 T1=80000 target_noise=0.3 target_noise_clip=0.3"
  # Recipe gap or defect? On walker2d and ant rejax's TD3 learns where ours at recipe=fast does not
  # (TIME_TO_RETURN.md, seed 0: 1,372 and 803 against 260 and 168). Our TD3 at rejax's settings
  # (Adam 3e-4, no normalisation, i.i.d. Gaussian exploration 0.3 kept for the whole run: OU with
  # theta = dt = 1 is n = sigma N(0,1); target noise 0.2 clipped at 0.5), then recipe=fast with only
  # the exploration and target noise changed to those.
  [walker2d_td3_rejax]="env=walker2d method=td3 $rejax_rate $(gauss 0.3) $long"
  [walker2d_td3_fast_gauss]="env=walker2d method=td3 normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 $(gauss 0.3) $long"
  [ant_td3_rejax]="env=ant method=td3 $rejax_rate $(gauss 0.3) $long"
  # TD3fG at rejax's settings (the TD3 rows above): on walker2d and ant at 100k steps, and on
  # halfcheetah at the search's 50k (against base, norm and norm_lr1e-3)
  [ant_td3fg_rejax]="env=ant $rejax_rate $(gauss 0.3) $long"
  [walker2d_td3fg_rejax]="env=walker2d $rejax_rate $(gauss 0.3) $long"
  [halfcheetah_td3fg_rejax]="$rejax_rate $(gauss 0.3)"
  # the TD3 paper's exploration noise, 0.1, instead of rejax's 0.3 (with 0.3 the ant row's training
  # episodes are under 100 steps at 20k: the replay holds mostly falls)
  [ant_td3fg_rejax_noise0.1]="env=ant $rejax_rate $(gauss 0.1) $long"
  # The lever RECIPE_SEARCH.md names for ant (2026-12-22): the actor started from the generator, with
  # TD3fG's decaying BC term (a change to what TD3fG is, reported as one), and BC + fine-tune beside it
  # at the same settings (the same start without the BC term).
  [ant_td3fg_gen_init]="env=ant actor_init=generator $rejax_rate $(gauss 0.1) $long"
  [ant_bc_finetune_rejax]="env=ant method=bc_finetune $rejax_rate $(gauss 0.1) $long"
  # The levers the search had only moved together (the paper recipe against fast), one at a time
  # against the recipe as it is on halfcheetah (norm_lr1e-3): the paper's tau, its L2, its
  # 256-512-256 networks, and a larger batch
  [norm_lr1e-3_tau0.001]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 tau=0.001"
  [norm_lr1e-3_l2]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 weight_decay=1e-4"
  [norm_lr1e-3_nets256-512-256]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 actor_hidden=256,512,256 critic_hidden=256,512,256"
  [norm_lr1e-3_batch512]="normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 batch_size=512"
  # The lever the walker2d reading names (2026-12-22): SAC's exploration, where Brax's SAC reaches
  # 1,000 on two of three seeds and TD3 (ours and rejax's) none. Our SAC learner (tanh-Gaussian actor,
  # learned temperature, target entropy -0.5 per action dimension and initial temperature 1, as
  # Brax's SAC), one actor step per critic step (policy_delay=1, as Brax's SAC) and observation
  # normalisation on (as Brax's SAC ran), at fast's walker2d rate
  # (Adam 3e-4): alone (method=td3 learner=sac: no demos) and with TD3fG's decaying BC term.
  [walker2d_sac]="env=walker2d method=td3 learner=sac policy_delay=1 normalize_obs=true $long"
  [walker2d_td3fg_sac]="env=walker2d learner=sac policy_delay=1 normalize_obs=true $long"
  [ant_td3_fast_gauss]="env=ant method=td3 normalize_obs=true actor_lr=1e-3 critic_lr=1e-3 $(gauss 0.3) $long"
  # Sample-efficient critics, one lever at a time against recipe=fast's TD3 on each env (walker2d
  # and ant: the *_td3_rejax rows are recipe=fast there; halfcheetah: norm_lr1e-3_td3 at 100k).
  # LayerNorm after every hidden layer of the critics (RLPD's), then of the actor too.
  [walker2d_td3_ln]="env=walker2d method=td3 $rejax_rate $(gauss 0.3) critic_layernorm=true $long"
  # CrossQ as its paper runs TD3 with it (BatchRenorm in actor and critics, no target networks, the
  # joint forward pass, Adam 1e-3 with beta1 0.5, policy delay 3), at our 256-256 widths first
  [walker2d_td3_crossq]="env=walker2d method=td3 $crossq $(gauss 0.3) $long"
  [ant_td3_crossq]="env=ant method=td3 $crossq $(gauss 0.1) $long"
  [halfcheetah_td3_crossq]="method=td3 $crossq $long"
  [walker2d_td3fg_crossq]="env=walker2d $crossq $(gauss 0.3) $long"
  [ant_td3fg_crossq]="env=ant $crossq $(gauss 0.1) $long"
  [halfcheetah_td3fg_crossq]="$crossq $long"
  # The hand-over on ant (against ant_td3fg_rejax_noise0.1, which is recipe=fast's TD3fG there), one
  # mechanism at a time: the residual actor (the generator plus a correction of at most 0.5, started at
  # zero), the gated schedule clock (the BC decay advances only while the actor holds 80% of the
  # generator's return), a 10k-step generator warm-up of the critic; then the residual actor on CrossQ
  [ant_td3fg_residual]="env=ant $rejax_rate $(gauss 0.1) residual_actor=true $long"
  [ant_td3fg_gate]="env=ant $rejax_rate $(gauss 0.1) handover_gate=true $long"
  [ant_td3fg_genwarm]="env=ant $rejax_rate $(gauss 0.1) generator_warmup=10000 $long"
  [ant_td3fg_residual_crossq]="env=ant $crossq $(gauss 0.1) residual_actor=true $long"
  # ant_td3fg_gate's log (2026-12-24): with the BC weight held at its start (gamma 1, delta 0.2) the
  # actor still drifts from the generator (BC MSE 0.026 -> 0.041 over 10k-30k) while Q(s, pi) grows
  # from 1 to 22: the Q term's gradient outweighs BC's. TD3+BC's normalised Q term, alone and gated
  [ant_td3fg_normq]="env=ant $rejax_rate $(gauss 0.1) normalize_q=true $long"
  [ant_td3fg_gate_normq]="env=ant $rejax_rate $(gauss 0.1) handover_gate=true normalize_q=true $long"
  # ant_td3fg_normq's log: the normalised Q term keeps the actor nearer the generator (BC MSE 0.014-0.017
  # at 15k-25k against 0.035-0.041) but a random actor that near still has lost the gait (160-520).
  # The three together: start at the generator (residual), hold the decay while the actor falls below
  # 80% of it (gate), and a Q term that BC can outweigh (normalize_q)
  [ant_td3fg_residual_gate_normq]="env=ant $rejax_rate $(gauss 0.1) residual_actor=true handover_gate=true normalize_q=true $long"
  # ant_td3fg_residual_gate_normq's log: the residual still leaves the generator within the first 5k
  # updates (804 at 10k, 383 at 15k), before the critic has seen the generator's own data. All four:
  # 20k env steps of the generator acting while the critic learns and the actor stays on it first
  [ant_td3fg_residual_genwarm]="env=ant $rejax_rate $(gauss 0.1) residual_actor=true handover_gate=true normalize_q=true generator_warmup=20000 $long"
  # The warm-up, the lever that helped most on ant, on CrossQ's critic (which ranks the generator's actions
  # with no target network to lag behind): alone, and with the other three hand-over mechanisms.
  # These three evaluate on 50 episodes, not 5: ant's generator itself has a per-episode spread of about
  # 0.6 of its mean, so the lowest of twenty 5-episode evaluations of the generator is near half its mean
  # and the target "never below 80%" could not be judged (experiments/results/evaluation_spread_ant.md)
  [ant_td3fg_crossq_genwarm]="env=ant $crossq $(gauss 0.1) generator_warmup=20000 $long eval_episodes=50"
  [ant_td3fg_crossq_residual_genwarm]="env=ant $crossq $(gauss 0.1) residual_actor=true handover_gate=true normalize_q=true generator_warmup=20000 $long eval_episodes=50"
  # BC + fine-tune, which starts as the generator's copy, with the critic warmed up under the generator
  # first (the simplest test of the warm-up: the actor is already the generator); a plain-MLP copy, so
  # on the 2018 critic (batchrenorm needs layers the copy lacks)
  [ant_bc_finetune_genwarm]="env=ant method=bc_finetune $rejax_rate $(gauss 0.1) generator_warmup=20000 $long eval_episodes=50"
  # experiments/results/correction_size_ant.md: ant's generator keeps 0.74-0.90 of its return under a random
  # correction of 0.03 per action dimension and 0.18-0.20 under 0.15, so the residual of
  # ant_td3fg_residual_genwarm (up to 0.5) had room to lose the gait; here it may move 0.03 at most
  [ant_td3fg_residual_genwarm_scale0.03]="env=ant $rejax_rate $(gauss 0.1) residual_actor=true residual_scale=0.03 handover_gate=true normalize_q=true generator_warmup=20000 $long eval_episodes=50"
  # SimBa's residual critic (2 blocks of width 256, LayerNorm) at recipe=fast's walker2d values
  [walker2d_td3_simba]="env=walker2d method=td3 $rejax_rate $(gauss 0.3) critic_residual=true $long"
)
order=(base norm norm_envs20_utd0.25 norm_lr1e-3 norm_lr1e-3_envs20_utd0.25 norm_lr1e-3_td3 norm_lr1e-3_c_bc30 norm_c_bc30 norm_td3 lr1e-3 envs20_utd0.25 c_bc30 td3 envs10 batch128 c_bc_sweep ant_fast_c_bc_sweep ant_lr3e-4_c_bc30 walker2d_lr3e-4 ant_fast_c_bc300 walker2d_td3_rejax walker2d_td3_fast_gauss ant_td3_rejax ant_td3_fast_gauss ant_td3fg_rejax walker2d_td3fg_rejax halfcheetah_td3fg_rejax ant_td3fg_rejax_noise0.1 ant_td3fg_gen_init ant_bc_finetune_rejax norm_lr1e-3_tau0.001 norm_lr1e-3_l2 norm_lr1e-3_nets256-512-256 norm_lr1e-3_batch512 walker2d_sac walker2d_td3fg_sac walker2d_td3_ln walker2d_td3_crossq ant_td3_crossq halfcheetah_td3_crossq walker2d_td3fg_crossq ant_td3fg_crossq halfcheetah_td3fg_crossq walker2d_td3_simba ant_td3fg_residual ant_td3fg_gate ant_td3fg_genwarm ant_td3fg_residual_crossq ant_td3fg_normq ant_td3fg_gate_normq ant_td3fg_residual_gate_normq ant_td3fg_residual_genwarm ant_td3fg_crossq_genwarm ant_td3fg_crossq_residual_genwarm ant_bc_finetune_genwarm ant_td3fg_residual_genwarm_scale0.03)
if [ "${1-}" = "--keys" ]; then  # every variant's keys, expanded, in order (what recipe_search.py reports)
  printf '_common\t%s\n' "$common"
  for name in "${order[@]}"; do printf '%s\t%s\n' "$name" "${variant[$name]}"; done
  exit 0
fi
known=("${order[@]}")
[ $# -gt 0 ] && order=("$@")

for name in "${order[@]}"; do
  keys=${variant[$name]-}
  if [ -z "${variant[$name]+set}" ]; then echo "unknown variant $name; known: ${known[*]}" >&2; exit 2; fi
  if [ -f "$store/$name/done" ]; then echo "[search] $name: done"; continue; fi
  dir="$runs/$name"
  base_keys=""
  for kv in $common; do  # a variant's own value of a common key replaces it
    case " ${keys#SWEEP } " in *" ${kv%%=*}="*) ;; *) base_keys="$base_keys $kv" ;; esac
  done
  start=$(date +%s)
  echo "[search] $name: $keys ($(date -u +%H:%M))"
  if [[ $keys == SWEEP* ]]; then
    if [ -d "$dir" ]; then resume="resume=true"; else resume=""; fi
    $py -m td3fg_jax.sweep $base_keys ${keys#SWEEP } sweep_dir="$dir" $resume || exit $?
    folders=$(find "$dir" -mindepth 1 -maxdepth 1 -type d ! -name '_*')
  else
    if [ -f "$dir/config.json" ]; then resume="resume=true"; else resume=""; fi
    $py -m td3fg_jax.run $base_keys $keys run_dir="$dir" $resume || exit $?
    folders=$dir
  fi
  for folder in $folders; do
    sub=$store/$name/$([ "$folder" = "$dir" ] || basename "$folder")
    mkdir -p "$sub/metrics"
    cp "$folder/config.json" "$sub/"
    cp "$folder"/metrics/*.csv "$sub/metrics/"
  done
  echo "$keys" > "$store/$name/keys"
  echo "$(( $(date +%s) - start )) s wall on $(date -u +%Y-%m-%d), load $(cut -d' ' -f1-3 /proc/loadavg)" > "$store/$name/done"
  echo "[search] $name: $(cat "$store/$name/done")"
done

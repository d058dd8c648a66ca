#!/usr/bin/env bash
# A 2-part GPU site for training and pretraining jobs (warp, mujoco, mujoco-warp, rsl-rl and their
# dependencies; no usd-core/newton, which only USD export needs): one staging call fewer than
# ../shared/gpu/prepare.sh's three parts. Run prepare.sh once first (this repacks its cache).
#
#   bash experiments/gpu_pack_min.sh        # writes .gpu/m1, .gpu/m2 (ignored: keep .gpu/ in .git/info/exclude)
#   run 1: mkdir -p /tmp/stage && cp .gpu/m1/part.00 /tmp/stage/          carry [".gpu/m1"]
#   run 2 (within 30 s): bash .gpu/m2/stage.sh && . /tmp/site/env.sh && <command>   carry [".gpu/m2", ...]
set -euo pipefail
cache=$(ls -d "${XDG_CACHE_HOME:-$HOME/.cache}"/gpu-site/*/ 2>/dev/null | head -1)
[[ -n $cache && -f $cache/site.tar.xz ]] || { echo "gpu_pack_min: no prepare.sh cache; run bash ../shared/gpu/prepare.sh first" >&2; exit 2; }
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
mkdir "$work/site"
xz -dc -T0 "$cache/site.tar.xz" | tar xf - -C "$work/site"
(cd "$work/site" && rm -rf pxr usd_core* newton newton-* newton_usd_schemas*)
tar cf - -C "$work/site" . | xz -T0 -9e > "$work/site.tar.xz"
rm -rf .gpu/m1 .gpu/m2 && mkdir -p .gpu/m1 .gpu/m2
(cd "$work" && split -b 44000000 -d site.tar.xz part. && sha256sum site.tar.xz > site.sha256)
mv "$work/part.00" .gpu/m1/ && mv "$work/part.01" .gpu/m2/ && mv "$work/site.sha256" .gpu/m2/
[[ ! -e $work/part.02 ]] || { echo "gpu_pack_min: the pack needs more than 2 parts" >&2; exit 1; }
cat > .gpu/m2/stage.sh <<'STAGE'
#!/usr/bin/env bash
# Last part of the minimal GPU site: check it, unpack to /tmp/site, write /tmp/site/env.sh.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
[[ -f /tmp/stage/part.00 ]] || { echo "stage: part.00 missing: the machine is fresh, run the m1 step first" >&2; exit 3; }
cat /tmp/stage/part.00 "$here/part.01" > /tmp/stage/site.tar.xz
(cd /tmp/stage && sha256sum -c --quiet "$here/site.sha256")
rm -rf /tmp/site && mkdir -p /tmp/site
xz -dc -T0 /tmp/stage/site.tar.xz | tar xf - -C /tmp/site
rm -f /tmp/stage/site.tar.xz /tmp/stage/part.*
echo 'export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 GIT_PYTHON_REFRESH=quiet' > /tmp/site/env.sh
. /tmp/site/env.sh
python3 -c "import warp, mujoco, mujoco_warp, rsl_rl; print('gpu site ready: warp', warp.__version__, 'mujoco', mujoco.__version__)"
STAGE
chmod +x .gpu/m2/stage.sh
du -sh .gpu/m1 .gpu/m2

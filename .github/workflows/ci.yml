# One job per package, run only when that package or one it depends on changes; each runs the same command as
# `./run test PACKAGE` (lint, then the package's tests in an environment holding only what it declares).
# `.ci/run` (= `./run test`) stays the single local entry point and runs all of these plus the cross-package tests.
name: ci

on:
  push:
    branches: [main]
  pull_request:

env:
  UV_PYTHON_DOWNLOADS: never
  MUJOCO_GL: egl

jobs:
  changes:
    runs-on: ubuntu-24.04
    outputs:
      packages: ${{ steps.filter.outputs.changes }}
    steps:
      - uses: actions/checkout@v4
      - uses: dorny/paths-filter@v3
        id: filter
        with:
          # each package: its own folder and those of the packages it depends on (see each pyproject.toml)
          filters: |
            packages/deltawam-common: &common [packages/deltawam-common/**, uv.lock, run]
            deltatok: &deltatok [*common, deltatok/**]
            deltaworld: &deltaworld [*deltatok, deltaworld/**]
            action-dit: &action-dit [*common, action-dit/**]
            envs: &envs [*common, envs/**]
            robot-piper: &robot-piper [*common, robot-piper/**]
            packages/deltawam: &deltawam [*deltaworld, *action-dit, *envs, *robot-piper, packages/deltawam/**]
            packages/lerobot-policy-deltawam: [*deltawam, packages/lerobot-policy-deltawam/**]

  package:
    needs: changes
    if: needs.changes.outputs.packages != '[]'
    strategy:
      fail-fast: false
      matrix:
        package: ${{ fromJSON(needs.changes.outputs.packages) }}
    runs-on: ubuntu-24.04
    timeout-minutes: 45
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: astral-sh/setup-uv@v6
        with:
          enable-cache: true
      - run: sudo apt-get update -qq && sudo apt-get install -y -qq ffmpeg libegl1
      - run: DELTAWAM_PYTHON="$(command -v python3.12)" ./run test ${{ matrix.package }}

  cross-package:
    runs-on: ubuntu-24.04
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: astral-sh/setup-uv@v6
        with:
          enable-cache: true
      - run: sudo apt-get update -qq && sudo apt-get install -y -qq ffmpeg libegl1
      - run: DELTAWAM_PYTHON="$(command -v python3.12)" ./run true && uv run --frozen pytest tests -p no:cacheprovider

  # Each package from its built wheel alone, without extras (what `pip install deltaworld` gives): installs with the
  # locked versions, imports, answers --help. Catches an import of an undeclared or optional dependency.
  wheel:
    strategy:
      fail-fast: false
      matrix:
        package: [packages/deltawam-common, deltatok, deltaworld, action-dit, envs, robot-piper, packages/deltawam,
                  packages/lerobot-policy-deltawam]
    runs-on: ubuntu-24.04
    timeout-minutes: 20
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: astral-sh/setup-uv@v6
        with:
          enable-cache: true
      - run: sudo apt-get update -qq && sudo apt-get install -y -qq ffmpeg libegl1
      - run: DELTAWAM_PYTHON="$(command -v python3.12)" ./run wheels ${{ matrix.package }}

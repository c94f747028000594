#!/usr/bin/env bash
# HO-Flow, the paper's recipe end to end: GraspXL VAE pre-training -> GRAB VAE fine-tuning ->
# encoding -> flow pre-training on GraspXL -> flow fine-tuning on GRAB (and the same for
# DexYCB) -> sampling the GRAB / OakInk / DexYCB test pairs -> `hoflow evaluate` in both
# protocols -> the paper's table layout (WORK/paper_tables.md).
#
# The steps and their hyper-parameters (each cited to the paper) are defined once, in
# hoflow/commands/recipe.py; this script only names the dataset folders. See every command
# first with --dry-run (training behind torchrun: --launcher "torchrun --nproc_per_node 4 -m hoflow"):
#
#   GRASPXL=~/GraspXL GRAB=~/GRAB DEXYCB=~/DexYCB OAKINK=~/oakink MANO=~/mano \
#   CLIP=~/clip-vit-base-patch32 WORK=runs/paper recipes/paper.sh --dry-run
#
# Extra options go to `hoflow recipe paper` (hoflow recipe --help), e.g. --from 11 to restart
# at step 11, --preset paper for our improved objective and frame.
set -euo pipefail
exec hoflow recipe paper --graspxl "${GRASPXL:?set GRASPXL}" --grab "${GRAB:?set GRAB}" \
    --dexycb "${DEXYCB:?set DEXYCB}" --oakink "${OAKINK:?set OAKINK}" \
    --mano-dir "${MANO:?set MANO}" --clip-dir "${CLIP:?set CLIP}" --work "${WORK:-runs/paper}" "$@"

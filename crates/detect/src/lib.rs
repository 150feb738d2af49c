//! Object detection for ViZDoom frames, labelled for free by the engine.
//!
//! The paper fine-tuned Faster R-CNN on 2,000 hand-labelled frames (93.21%
//! AP, 60 ms per image on a GPU). Here the labels buffer gives every frame's
//! boxes and masks ([`boxes`]), `slamdoom detect dataset` plays episodes and
//! writes them ([`dataset`]; the playing is `slamdoom_eval::detect_dataset`'s,
//! so this crate does not know the engine), and a small network learns them.
//!
//! # Why a CenterNet-style detector
//! - Doom's objects are sprites: flat, upright, few distinct looks per
//!   class, never rotated. A detector needs little capacity and no anchor
//!   tuning: one heatmap peak per object plus its size is enough.
//! - It must run in a few milliseconds on one CPU core. A centre heatmap
//!   at stride 4 needs no proposals and its cost is the backbone alone
//!   (~115 M multiply-adds at 160x120 at width 1, about twice that at
//!   the default width 1.5). CenterNet decodes with
//!   a 3x3 max filter instead of NMS, but Doom's pickups lie in rows: a
//!   quarter of the objects have a same-class neighbour within one output
//!   cell, and the max filter keeps one of the two. Per-class box NMS on
//!   the best cells (IoU 0.5, [`Suppression::Greedy`]) raised map50 from 0.620
//!   to 0.710 with the same weights.
//! - Segmentation + connected components was the alternative (the masks
//!   are in the dataset too), but pickups of one class lie side by side on
//!   Doom floors (ammo rows, medikit piles): their masks touch and merge
//!   into one box, costing recall at IoU 0.5. Centres keep them apart.
//! - Input: 160x120 (the engine's 320x240 halved, 4x cheaper than full
//!   size) at first, now 224x168 at detection (see Scale below); objects
//!   under ~6x6 frame pixels are "difficult" by the documented
//!   [`boxes::LabelRule`] and neither required nor penalised.
//! - The masks the labels buffer gives for free can feed an auxiliary
//!   segmentation loss in training (`--seg-weight`; one 1x1 head on the
//!   last features, unused at inference): a dense class signal on every
//!   cell, where the heatmap loss has positives only at object centres.
//!   Measured: no gain at the default budget (map50 0.428 vs 0.429), so it
//!   was removed, with the other options measured without gain (space-to-
//!   depth input, the stem, output stride 2, separable layers, ln(size)
//!   regression, the quality loss weighed by score, early crops, the
//!   weight average, the second stage's pixels and hit target; see
//!   `results/detect.md`).
//! - Width: channels 24-48-96-192 by default (`--width 1.5`). Measured at
//!   3,000 iterations on the same data: width 1 map50 0.356, space-to-depth
//!   full-resolution input 0.372, width 1.5 0.416; at 12,000 iterations
//!   width 1.5 reaches 0.515 (width 1 at 9,000: 0.444), and with twice the
//!   data (80 episodes) and 20,000 iterations 0.615 (all with 3x3-peak
//!   decoding). Regressing ln(box
//!   size) instead of the size in cells (`--log-size`) gave 0.421 vs 0.416
//!   at 3,000 iterations, within noise, so it was removed.
//! - Arithmetic: on a CPU with native bf16 (AVX512-BF16/AMX) training and
//!   inference run in bf16 mixed precision by default (`--precision
//!   auto`): 1.5x the training images/s and 2.9 vs 5.1 ms per frame for
//!   the same map50 (0.515 vs 0.516). Without native bf16 it is f32: on an
//!   AVX2-only core (AMD Zen 3) the default detector takes 28.8 ms a
//!   detection against 7.1 with bf16, and its training 67 instead of 25
//!   minutes, for the same map50 (`results/detect-eval-fresh-clone-zen3.json`).
//!   On an older AVX2 core (Zen 1, 128-bit units) [`cost`] shows the
//!   bound: a detection is 1,146 M multiply-adds run at 1.05x the core's
//!   matrix-multiply rate (59 ms), so 8 ms would need a 7.4x cut; a
//!   network cut to fit (width 1, detection at 160x120 without the flip
//!   test, 9,000 iterations on 128x96 crops, no second stage: 27.9 min of
//!   training) made map50 0.706 at 12.1 ms and 0.645 at 8.8 ms at
//!   128x96 (`results/detect-eval-fast*.json`): on such a core the three
//!   targets exclude each other.
//!
//! - Box precision was the limit once decoding kept neighbours: with box
//!   NMS, map30 was 0.866 but map50 0.710, and most misses had a detection
//!   of their class at IoU 0.2-0.5 (small boxes ~20% too large or 2 px
//!   off). A GIoU loss on the box regressed at each centre
//!   (`--giou-weight`, default 2) and repeat-factor sampling of images
//!   showing rare classes (`--repeat-threshold`, default 0.3: high-grade
//!   weapons appear in 10% of the frames) were measured at 4,000
//!   iterations on the 160-episode set (`results/detect-ablation-4k.json`):
//!   map50 0.575 without either, 0.606 / 0.615 with GIoU weight 1 / 2,
//!   0.643 with both. Tried and not kept: dense box regression over every
//!   Gaussian cell (TTFNet-style: 0.517) and a full-resolution stem
//!   (`--stem`: 0.619 vs 0.606, but half the training images/s and 4.3 vs
//!   3.0 ms per frame; since removed).
//! - With those (22,000 iterations on whole 160x120 frames; 26 min of
//!   training here): map50 0.798 on 4,887 held-out frames, 0.815 with the
//!   flip test at inference (the frame and its mirror in one batch: 3.7
//!   instead of 3.1 ms; on by default), `results/detect-eval-160ep.json`.
//!   Small objects were the misses (recall 0.81 vs 0.92 for large ones).
//! - Scale: detection runs on whole frames area-resampled to 224x168
//!   ([`dataset::AreaResize`]; `--input`), while training keeps the cost
//!   of 160x120: each training frame is resampled to 160x120, 192x144 or
//!   224x168 (`--scales`) and a random 160x120 crop of it is taken
//!   (`--crop`; boxes cut to under half their area are ignored). The same
//!   weights detect small objects better the larger the input (recall
//!   0.64 / 0.76 / 0.84 at 160 / 192 / 224 wide, 4,000 iterations) and
//!   large ones worse (0.87 → 0.83: they outgrow the ~87-pixel receptive
//!   field); a residual 3x3 convolution of dilation 2 at stride 16
//!   (`--no-context` drops it) widens it to ~150 pixels (large recall
//!   0.836 → 0.859 at 192x144) for 14% of the training speed, paid by
//!   19,500 instead of 22,000 iterations (without it, 22,000 iterations
//!   in the same time made 0.837: `results/detect-eval-noctx.json`). All
//!   together, same data and training time: map50 0.846 (0.815 before), 6.0 ms per frame with
//!   the flip test (`results/detect-eval-ms.json`; 224x168 was chosen on
//!   these val frames over 192x144, 0.840 at 5.3 ms). An exponential
//!   moving average of the weights (`--ema`) added nothing on top (0.8457
//!   vs 0.8464), so it was removed.
//! - Decoding in clutter: half of the held-out objects overlap another of
//!   their class (piles of pickups, monsters in a crowd), and greedy box
//!   NMS removes the weaker of two boxes that overlap by more than its
//!   IoU. Gaussian Soft-NMS (Bodla et al. 2017, the paper's σ = 0.5;
//!   [`target::Suppression`]) lowers their scores instead: map50 0.846 →
//!   0.859 with the same weights, and the flip test averaging the centre
//!   offsets as well ([`model::Outputs::merge_flipped`]) **0.862**
//!   (`results/detect-eval-soft.json`), 6.0 ms per frame. An error
//!   breakdown of those detections (`studies/detect_errors.py`,
//!   `results/detect-errors-soft.json`): with every detection that
//!   overlaps an object of its class by IoU 0.1-0.5 given that object's
//!   box, map50 would be 0.955; with every class confusion fixed, 0.874;
//!   without background detections, 0.867. Box placement is the limit,
//!   and most of the badly placed boxes span two objects of one class
//!   (637 of 1,179 such misses at score 0.3).
//! - A fourth training scale above the detection size (256x192, so that
//!   objects are also seen larger than at detection; training images
//!   drawn from 160x120 to 256x192, detection still at 224x168): map50
//!   0.862 → **0.870** at the same training time
//!   (`results/detect-eval-s256.json`; chosen on the same val frames).
//!   An output stride of 2 (`--stride 2`, a P2 level feeding the head; removed) to
//!   keep such pairs apart did not help at 4,000 iterations (map50 0.620
//!   vs 0.666, 29% slower training: `results/detect-ablation-4k.json`),
//!   nor did a GIoU weight of 4 instead of 2 (0.637 vs 0.677).
//! - Scoring boxes by their quality: with Soft-NMS, 75% of the objects
//!   whose best box was misplaced had a correct box too, ranked lower
//!   (median score 0.19): the heatmap says how close a cell is to *a*
//!   centre, not how good the box it regresses is, and a cell between two
//!   neighbours of one class regresses a box spanning both. A box-quality
//!   head (one 1x1 convolution, a logit per class and cell,
//!   [`model::CenterNet::with_quality`]) learns, at every cell inside an
//!   object's box, the IoU of that cell's regressed box with the object
//!   (cross-entropy to the IoU, as IoU-aware RetinaNet, Wu et al. 2020;
//!   see [`target`]); a detection scores heatmap × quality
//!   ([`model::Outputs::rescored`]). Same data and schedule: map50 0.870
//!   → **0.886**, every class up (`results/detect-eval-quality.json`); the
//!   same weights scored by the heatmap alone make 0.867, so the gain is
//!   the rescoring (quality² 0.884, quality^0.5 0.881). Training costs ~2%
//!   more per image. Scores are lower than before (a box's score now
//!   includes its expected IoU): at 0.3, precision 0.94 and recall 0.76-0.82
//!   instead of 0.84 and 0.87-0.90, so a consumer's threshold wants
//!   choosing again. Of the objects still lost to a box spanning two of a
//!   class (score ≥ 0.3), 1,069 of 1,100 overlap or touch their partner
//!   (`results/detect-errors-quality.json`), so the cells between such a
//!   pair already lie inside a supervised box.
//!   Weighting each cell's quality loss by its class score
//!   (`--quality-by-score`) made 0.888, within the 0.002 between two
//!   trainings, so it was removed.
//! - Tried at 4,000 iterations against these defaults
//!   (`results/detect-ablation-4k.json`, `runs_heads`): a decoupled head
//!   (`--box-head`: sizes, offsets and quality read their own 3x3 layer)
//!   moved the four common classes by -0.002 on average and the rare
//!   hg_weapon, which swings by as much between runs at that budget, by
//!   +0.15, for 17-20% more inference time (it would take the default
//!   detector past 8 ms): kept as an option, off. Boxes
//!   regressed at the 8 cells around each centre too (FCOS-style centre
//!   sampling, weight 0.5) lowered every class (map50 0.726 → 0.632), and
//!   box voting after Soft-NMS lowered monsters (0.806 → 0.780): both
//!   removed.
//! - Where the boxes go wrong (`examples/centre_boxes.rs`,
//!   `results/detect-centre-boxes.json`, the RGB network): the box
//!   regressed at an object's own centre cell overlaps it by IoU ≥ 0.5 for
//!   96% of the objects alone and 93% of those whose box meets another of
//!   their class; most objects missed at score 0.3 had a right box at
//!   their centre, scored low (mean 0.16-0.21 against 0.52-0.54 for the
//!   found ones). Of the 1,377 false positives at score ≥ 0.3, 894 are
//!   merges (the union of two objects of their class fits them better
//!   than either) and 1,061 sit within half a cell of an object's centre,
//!   at IoU 0.3-0.5 with it: the centre cell itself regresses a box that
//!   reaches over a same-class neighbour. What colour alone cannot tell
//!   apart, one sprite of a class in front of another, the depth buffer
//!   does: the two stand at different depths. (With the depth plane
//!   below: 712 merges instead of 894, 1,235 false positives instead of
//!   1,377, 3,310 objects missed at score 0.3 instead of 3,592.)
//! - Depth (RGB-D, on by default; `--no-depth` for RGB only): the engine's
//!   depth buffer, stored by `slamdoom detect dataset` beside each frame,
//!   is area-resampled with the frame and read as a fourth input plane
//!   (the brightness jitter leaves it alone); only the first convolution
//!   grows, so training and detection cost what they did (500-iteration
//!   A/B: 47.2 vs 48.2 s; detection 6.5-7.0 against 6.4-6.5 ms, timed
//!   alternately: `results/detect-infer-ab.json`). At 4,000 iterations
//!   every class rose (the four common ones +0.017 on average, monsters
//!   0.806 → 0.836); the full schedule made map50 **0.896** against 0.886
//!   / 0.885 for two seeds of the RGB network
//!   (`results/detect-eval-depth.json`; monster 0.895 → 0.914, hg_ammo
//!   0.878 → 0.888, other 0.912 → 0.922, hg_weapon 0.801 → 0.815, health
//!   0.945 → 0.942), at 17,500 iterations instead of 19,500 too (0.896,
//!   `results/detect-eval-depth-17500.json`: now the default, 24.7 min of
//!   training); a second seed made 0.891 (`detect-eval-depth-seed2.json`;
//!   hg_weapon, the rarest class, 0.789), so +0.008 over two seeds each.
//!   Error breakdown (`results/detect-errors-depth.json`):
//!   boxes put right 0.954, classes fixed 0.904, background removed
//!   0.898. The SLAM pipeline has the depth buffer anyway; a detector for
//!   RGB frames alone is `--no-depth`.
//! - For a CPU without native bf16 (`results/detect-screens-avx2.json`,
//!   AVX2-only Zen 3, f32), tried and not kept as defaults: depthwise
//!   separable stride-1 layers (`--separable`, since removed)
//!   detect in 13.1 instead of 29.3 ms with the flip test (7.7 without)
//!   and train 1.5x faster, but made map50 0.579 against 0.753 at 4,000
//!   iterations, every class lower; detecting at 256x192 instead of
//!   224x168 with the same weights made 0.898 against 0.896 for 1.3x the
//!   time (288x216: 0.880). Demoting a box that is the union of two other
//!   boxes of its class, a decoding rule aimed at the merges above
//!   (`studies/detect_merge_demotion.py`), lowered map50 at every setting
//!   tried on 20 unseen episodes (`results/detect-merge-demotion.txt`): the
//!   demoted boxes were mostly right, as an earlier check of the kind had
//!   found (`results/detect-merge-check.json`).
//! - The decoupled head (`--box-head`) at the full budget, where the
//!   4,000-iteration screen above could not tell: map50 **0.903** against
//!   0.896 / 0.891 for two seeds of the default, every class up
//!   (`results/detect-eval-boxhead.json`; one seed), for 13% more
//!   detection time (33.0 against 29.1 ms in f32). It stays an option: the
//!   gain is one seed's and just above the seeds' spread, and the cost
//!   would take the bf16 detector (7.1 ms) to the 8 ms target.
//! - A second stage ([`roi`], trained by [`roi_train`] after the detector,
//!   the detector frozen; on by default, `--roi-iterations 0` skips it):
//!   of the objects lost to a box spanning them and a same-class
//!   neighbour, 961 of 1,099 had a correct box too, ranked lower (median
//!   score 0.19; `studies/detect_merge_rescue.py`,
//!   `results/detect-merge-rescue.json`), so the ranking, not the boxes, was at fault. A small head
//!   reads each candidate box's features (a 5x5 grid of bilinear samples
//!   over the box enlarged by a quarter, on the top pyramid level reduced
//!   to 32 channels; two hidden layers of 192) and predicts its IoU with
//!   the best object of its class; a detection scores heatmap × quality ×
//!   IoU^0.5 (now the odds form below). Trained 3,000 iterations (5,000
//!   by default now, see the last item) on the frozen default detector's
//!   candidates (8.4 min here), measured on the same weights
//!   (`results/detect-roi.json`): map50 0.8958 → **0.9046** on the 4,887
//!   held-out frames (health 0.942 → 0.954, hg_weapon 0.828 → 0.843,
//!   other 0.922 → 0.930, hg_ammo 0.878 → 0.892, monster 0.909 → 0.904)
//!   and 0.8895 → 0.9001 on 20 further episodes, on which the power 0.5
//!   was chosen (powers 0.25 / 0.75 there: 0.8991 / 0.8982; power 1 on
//!   the held-out frames: 0.8989).
//!   Tried and not kept: the head also moving the box edges (L1 to the
//!   object, IoU of the moved box: 0.8896 with the moves alone, the
//!   detector's GIoU-trained boxes are finer than a 5x5 grid of stride-4
//!   cells), a head twice as wide (0.9054, +5% detection time, 20% slower
//!   to train), 128 instead of 64 candidate cells per training frame
//!   (0.9027; 0.8979 on the further episodes), averaging the IoU read in
//!   the flip test's mirror image (0.9047 for +2 ms). An option, off by
//!   default, then removed: the head also reading 8x8 samples of the
//!   input image over the box (`--roi-pixels`: 0.9060, and 0.9013 against
//!   0.9001 on the further episodes, for ~3% more detection time;
//!   `results/detect-roi-pixels.json`; see the 5,000-iteration stage
//!   below).
//!   With the stage, decoding uses Soft-NMS at σ = 0.3
//!   ([`DEFAULT_DECODING_ROI`]; 0.5 without one): the stage scores a
//!   duplicate box of an object about as high as the box it duplicates,
//!   so duplicates want a stronger decay. On the further episodes σ 0.25 /
//!   0.3 / 0.5 / 0.7 made 0.9048 / **0.9050** / 0.9001 / 0.8914; held out
//!   0.9046 → **0.9109**, every class up (`results/detect-soft-sigma-roi.json`).
//! - Decoding per class ([`tune`](mod@tune), `slamdoom detect tune`): a σ and a
//!   stage power for each class, chosen on the further episodes from a
//!   7 x 6 grid (0.9050 → 0.9082 there), made **0.9108** against 0.9109
//!   held out (monster +0.002, hg_weapon −0.002); the best such choice for
//!   the held-out frames themselves, a ceiling no tuning reaches, is
//!   0.9122 (`results/detect-tune-per-class.json`). So the tool stays a
//!   tool: `train` does not run it and a checkpoint without a tuned
//!   decoding keeps the defaults.
//! - What a better stage could give (`examples/dump_candidates.rs`, then
//!   `studies/detect_decoding_study.py`, `results/detect-roi-logit.json`):
//!   98.0% of the held-out objects have a candidate of their class at IoU
//!   ≥ 0.5, and with the stage's IoU replaced by the true one map50 would
//!   be 0.944-0.953 (powers 0.5-2). Among candidates near an object the
//!   stage alone tells right boxes (IoU ≥ 0.5) from wrong ones better
//!   (AUC 0.908) than the first stage's score (0.744) or score × IoU^0.5
//!   (0.804): a product lets the stage lower scores only. So the default
//!   scoring multiplies the odds instead ([`RoiScore::Logit`],
//!   [`DEFAULT_ROI_SCORE`]: σ(logit score + logit IoU + 2)): 0.9050 →
//!   **0.9122** on the further episodes, where it was chosen, and 0.9109 →
//!   **0.9140** held out, every class up (monster 0.913 → 0.919, other
//!   0.932 → 0.936). Not kept: a stage trained on 120 fresh episodes
//!   instead of the detector's training frames (0.9102 held out: the
//!   detector does not flatter its own training frames enough to matter),
//!   IoU-guided NMS (the cluster's best-IoU box kept at its best score:
//!   0.8954 / 0.9017 at τ 0.4 / 0.6 on the further episodes).
//! - A rescoring of each candidate by the frame's other candidates
//!   ([`relate`], `slamdoom detect tune --relations`, fitted on the
//!   further episodes): 0.9140 → 0.9157 held out (hg_weapon 0.862 →
//!   0.875, monster 0.919 → 0.915; map30 0.955 → 0.961) for 0.5-1.1 ms more a
//!   detection; an option, not the default.
//! - On a CPU with native bf16 and AVX-512 (AMD Zen 5) the detector of
//!   17,500 iterations (the default until the longer schedule below)
//!   trains in ~20 min and makes **0.9177 at 7.82 ms** a
//!   detection, stage included (`results/detect-eval-zen5.json`): the
//!   speed targets hold there, map50 does not (a second seed: 0.9132,
//!   6.92 ms). A `--box-head` detector
//!   trained there made the same 0.9177 (7.78 ms).
//! - Ensembles ([`Detector::add_partner`], `detect eval --ensemble DIR`):
//!   further checkpoints detect the same frame, each with its own second
//!   stage's IoUs, and their candidates are pooled before the rescoring
//!   and Soft-NMS, or fused by a vote ([`detector::vote`], `--vote
//!   0.55`, weighted boxes fusion's rule applied to each candidate: its
//!   score averaged over the detectors with its best same-class match in
//!   each other one's candidates, 0 where none reaches the IoU, its box
//!   the score-weighted mean; every candidate kept, so Soft-NMS still
//!   separates neighbours). The default and the box-head detector:
//!   pooled **0.9207**, with relations fitted on the pooled candidates
//!   0.9234, by the vote **0.9251** (hg_ammo 0.911, monster 0.930),
//!   14.5-15 ms a detection (`results/detect-eval-ensemble-*.json`); two
//!   seeds of the default by the vote 0.9226; all three **0.9267** at
//!   21.9 ms (pooled 0.9215); with a second box-head seed (0.9184 alone)
//!   four make **0.9288** at 31.0 ms, each member adding less. On
//!   the tuning episodes the vote's IoU hardly matters (0.4 / 0.55 / 0.7:
//!   0.9206 / 0.9205 / 0.9200 against 0.9167 pooled). Relations fitted on
//!   pooled candidates hurt after a vote (0.9041), so a vote leaves them
//!   out; `detect tune` fits and decodes pooled candidates only.
//! - Longer training (`detect eval --train --every 4` scores a quarter of
//!   the training frames): at 17,500 iterations the detector fitted its
//!   own training frames hardly better than held-out ones (map50 0.921
//!   against 0.918), so it was underfitting, not overfitting, and the
//!   Zen 5's bf16 left 10 of the 30 minutes unspent. On the same data,
//!   from scratch (`results/detect-iterations-zen5.json`): 23,000
//!   iterations made 0.925 held out (0.920 on the 20 tuning episodes,
//!   0.932 on training frames), 26,000 **0.928** (0.926, 0.937; every
//!   class up: health 0.964, hg_ammo 0.916, hg_weapon 0.883, monster
//!   0.934, other 0.944) in 29.1 min from the command to the checkpoint,
//!   second stage included. 26,000 is the default now; a second seed
//!   made 0.927 (two seeds 0.9277 against 0.9155 at 17,500: +0.012).
//!   Relations fitted on it add 0.0008 held out (0.9290; 0.9258 → 0.9274
//!   on the tuning episodes), hg_weapon up and monsters down as before. A
//!   detection costs what it did (7.0-7.9 ms in three alternating timings
//!   of every length on the same frames, relations 7.3-7.6): the 8 ms
//!   target holds, narrowly. The two seeds by the vote make **0.934**
//!   held out, the first result over 0.93, at 15.4 ms and twice the
//!   training. Loading the frames now runs on every core (45 → 28 s for
//!   the 20,073 training frames; byte-identical weights after a first
//!   iteration), a margin for the 30 minutes: the default command then
//!   trained the same weights in 27.6 min (`results/detect-eval-default-zen5.json`:
//!   0.9282 at 7.04 ms).
//! - A longer second stage (`results/detect-roi-length-zen5.json`): the
//!   stage, retrained alone on the frozen 26,000-iteration detector for
//!   2,000 / 3,000 / 4,000 / 5,000 iterations, made map50 0.9259 / 0.9282
//!   / 0.9297 / **0.9314** held out (0.9224 / 0.9258 / 0.9266 / 0.9273 on
//!   the tuning episodes); on the second seed 3,000 → 5,000 made 0.9271
//!   → 0.9278 (0.9256 → 0.9261). A stage's 1,000 iterations (~42 s) add
//!   more than the first stage's (~57 s, +0.0012), so the default stage
//!   is 5,000 iterations: the default command trained in **28 min 40 s**
//!   and made **map50 0.9314** at 6.8-7.6 ms a detection
//!   (`results/detect-eval-default-roi5000-zen5.json`; health 0.966,
//!   hg_ammo 0.917, hg_weapon 0.893, monster 0.935, other 0.946), map50
//!   by seed 1 only (seed 2: 0.9278). The stage trains on the frames the
//!   detector's training loaded ([`train::training_frames`],
//!   [`roi_train::train_roi_on`]), so they are decoded once. With `--roi-pixels` the 5,000-iteration stage
//!   made 0.9302 (0.9259 on the tuning episodes): not taken, and removed. Its peak
//!   learning rate 2e-3 instead of 1e-3, chosen on the tuning episodes
//!   (0.9273 → 0.9293 and 0.9261 → 0.9269 for the two seeds), made
//!   0.9314 → 0.9311 and 0.9278 → 0.9288 held out: the default now. The
//!   default command with it trained the same first stage again in
//!   **30 min 5 s** on a 5% slower day for the host (28 min 40 s before)
//!   and made **map50 0.9311** at 7.6 ms
//!   (`results/detect-eval-default-roi5000-lr2-zen5.json`; health 0.966,
//!   hg_ammo 0.916, hg_weapon 0.893, monster 0.934, other 0.947; map30
//!   0.962): map50 and detection time met, training time met on one of
//!   two days, by 80 s, and missed by 5 s on the other. Relations fitted
//!   on it (30 s on the tuning episodes: 0.9293 → 0.9310) add 0.0004 held
//!   out (0.9315, 7.1 ms; `results/detect-eval-default-lr2-relations-zen5.json`):
//!   still an option.
//! - Both stages train with an AdamW written as one pass over each
//!   variable's memory ([`adamw`]: 0.355 ms a step against libtorch's
//!   1.646 ms in the same `bench detector` call), and the second stage's
//!   head computes in bf16 like the network (415 against 366 frames/s,
//!   map50 within 0.0004 on two detectors;
//!   `results/detect-adamw-roi-bf16-zen5.json`). The default seed with
//!   the new optimiser made 0.9283, where it had made 0.9311: only the
//!   rounding differs, so that is one seed's run-to-run spread. The
//!   default command with both trained in 28 min 41 s on a fast stretch
//!   of the host (30 min 55 s for the same work hours earlier) and made
//!   0.9279 at 7.65 ms. With the time saved, the stage trains 6,000
//!   iterations by default: 0.9279 → 0.9284 and 0.9288 → 0.9300 held out
//!   for two seeds (0.9236 → 0.9243 and 0.9273 → 0.9288 on the tuning
//!   episodes), ~41 s more (`results/detect-roi-6000-zen5.json`): the
//!   default command trained in 29 min 58 s, the weights byte-identical
//!   to the stage retrained alone. Across seeds the default command makes
//!   map50 0.9284 / 0.9300 / 0.9300 held out for seeds 1 / 2 / 3 (mean
//!   0.9295; seed 2's stage on an earlier first stage; seed 3 trained in
//!   34 min 12 s on a slow hour of the host; `results/detect-seeds-zen5.json`).
//!   Tried and not taken: progressive resizing (`--early-crop 128x96`
//!   over the first half: ~10% less first-stage time, map50 0.9284 →
//!   0.9245; `results/detect-early-crop-zen5.json`; removed) and a 3x weight on
//!   the rarest class in the second stage's loss (0.9284 → 0.9288 held
//!   out, 0.9243 → 0.9238 on the tuning episodes;
//!   `results/detect-roi-class-weight-zen5.json`).
//!
//! See [`model`] for the network, [`target`] for targets, loss and decoding,
//! [`ap`] for the metric (PASCAL VOC all-point AP@0.5).
#![deny(missing_docs)]

pub mod adamw;
pub mod ap;
pub mod boxes;
pub mod cost;
pub mod dataset;
pub mod detector;
mod error;
pub mod eval;
pub mod model;
pub mod relate;
pub mod roi;
pub mod roi_train;
pub mod target;
pub mod train;
pub mod tune;
pub mod vis;

pub use ap::Detection;
pub use boxes::{BBox, GtBox, LabelRule};
pub use dataset::{Dataset, Split};
pub use detector::{
    Candidates, ClassDecoding, DEFAULT_DECODING, DEFAULT_DECODING_ROI, DEFAULT_DIR, DEFAULT_QUALITY_POWER,
    DEFAULT_ROI_SCORE, DetectOptions, Detector, DetectorMeta,
};
pub use error::{Error, Result};
pub use eval::{EvalReport, evaluate, evaluate_detections};
pub use roi::RoiScore;
pub use roi_train::{RoiProgress, train_roi, train_roi_on};
pub use target::Suppression;
pub use train::{TrainConfig, train, train_on, training_frames};
pub use tune::{RelationsReport, TuneGrid, TuneReport, fit_relations, tune};

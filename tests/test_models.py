"""Driving models and their LightningModules, on random batches of tiny size."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
import torchvision
from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import EarlyStopping
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from semdrive.contracts import feature_dim
from semdrive.experiment import (
    available_experiments,
    build_driving_model,
    build_lightning_module,
    check_experiment,
    compose_experiment,
)
from semdrive.models import (
    DriveletDiscriminator,
    FrontCamera,
    MapAttention,
    ResNet18Encoder,
    SegmentationMasks,
    VisualMapEncoder,
    promotion_vector,
    random_batch,
)
from semdrive.models.batch import DrivingBatch, NormalisationStats
from semdrive.perception.segmentation import load_segmentation
from semdrive.training import (
    EncoderPretrainModule,
    HumanLikeModule,
    ImitationModule,
    make_deterministic,
)
from semdrive.training.schedule import WarmupCosine

pytestmark = pytest.mark.filterwarnings(
    "ignore::lightning.fabric.utilities.warnings.PossibleUserWarning",
    "ignore:.*does not have many workers.*",
)

PAPER_EXPERIMENTS = {
    "xu2017": "Xu et al. 2017",
    "hecker2018": "Hecker et al. 2018",
    "camera": "1",
    "render": "2",
    "maps_only": "3",
    "semantic": "4",
    "segmask": "5",
    "attention": "6",
    "humanlike": "7",
    "full": "8",
}
# + the ablation's model, attention without the recovery streams and on the oracle's masks
EXPERIMENTS = {**PAPER_EXPERIMENTS, "semantic_only": "-",
               "attention_no_recovery": "6 (no recovery streams)",
               "attention_oracle": "6 (oracle masks)"}  # fmt: skip
ATTENDING = {"attention", "full", "attention_no_recovery", "attention_oracle"}
HUMAN_LIKE = {"humanlike", "full"}
B, K, FEATURES = 2, 2, feature_dim()  # tiny size: 64x36 camera, 48x48 renders (conf/size/tiny.yaml)


def tiny_batch(seed: int = 0, batch_size: int = B, feature_dim: int = FEATURES) -> DrivingBatch:
    return random_batch(
        batch_size, K, (36, 64), (48, 48), feature_dim, torch.Generator().manual_seed(seed)
    )


def build(name: str, *overrides: str) -> LightningModule:
    return build_lightning_module(compose_experiment(name, size="tiny", overrides=overrides))


def fit(module: LightningModule, batches: list[DrivingBatch], **trainer_args: int) -> Trainer:
    trainer = Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        **trainer_args,
    )
    trainer.fit(module, DataLoader(batches, batch_size=None))
    return trainer


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@pytest.fixture(autouse=True, scope="module")
def one_thread() -> Iterator[None]:
    """Tiny tensors gain little from a second thread, and on a loaded machine two OpenMP
    threads spin-wait on each other (ten times slower measured); one thread keeps the file
    fast everywhere."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def no_downloads(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a model tried to download weights")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", refuse)
    monkeypatch.setattr(torchvision.models.WeightsEnum, "get_state_dict", refuse)


def test_the_experiments_exist_with_their_paper_ids() -> None:
    assert set(available_experiments()) == set(EXPERIMENTS)
    for name, paper_id in EXPERIMENTS.items():
        assert compose_experiment(name, size="tiny").experiment.paper_model_id == paper_id
    with pytest.raises(ValueError, match="available: attention"):
        check_experiment("attenion")


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_experiment_predicts_drivelets(name: str, no_downloads: None) -> None:
    module = build(name)
    assert isinstance(module, HumanLikeModule if name in HUMAN_LIKE else ImitationModule)
    batch = tiny_batch()
    prediction = module(batch)
    assert prediction.drivelet.shape == (B, 3, 2)
    assert torch.isfinite(prediction.drivelet).all()
    expected_real = prediction.drivelet * module.net.target_std + module.net.target_mean
    torch.testing.assert_close(prediction.drivelet_real, expected_real)
    assert prediction.steering_deg.shape == prediction.speed_kmh.shape == (B,)
    if name in ATTENDING:
        assert prediction.attention.shape == (B, K, 19)
    else:
        assert prediction.attention is None
    # the command at t (what drives in closed loop), beside the paper's t+1..t+3 s
    assert prediction.command.shape == (B, 2)
    torch.testing.assert_close(
        prediction.command_real, prediction.command * module.net.target_std + module.net.target_mean
    )
    losses = module.net.compute_loss(batch, prediction)
    assert set(losses) == {"loss", "next_action_loss", "drivelet_loss", "command_loss"}
    assert losses["loss"].ndim == 0 and losses["loss"] > 0


def test_mask_models_predict_the_speed_with_a_class_masked_out() -> None:
    """The counterfactual probe: the t+1 s speed with the traffic-light (person) mask zeroed,
    for the models that read masks; the mask matters, so the speed moves."""
    module = build("segmask").eval()
    batch = {**tiny_batch(), "meta": [{}] * B, "target_raw": torch.zeros(B, 3, 2)}
    with torch.no_grad():
        out = module.predict_step(batch, 0)
        assert set(out["speed_without"]) == {"traffic_light", "person"}
        speed = out["drivelet"][:, 0, 1]
        for name, without in out["speed_without"].items():
            assert without.shape == (B,), name
            assert (without - speed).abs().max() > 0, name  # the mask reaches the speed
        assert build("camera").predict_step(batch, 0)["speed_without"] is None


def test_the_command_term_trains_the_command_at_t() -> None:
    """The loss's command term is SmoothL1 against batch["command"], weighted; it leaves the
    paper's t+1 s term alone."""
    module = build("maps_only")
    batch = tiny_batch()
    prediction = module(batch)
    exact = {**batch, "command": prediction.command.detach()}
    losses = module.net.compute_loss(exact, prediction)
    assert float(losses["command_loss"]) == 0.0
    far = module.net.compute_loss(
        {**batch, "command": prediction.command.detach() + 10}, prediction
    )
    assert float(far["command_loss"]) > 9 and far["next_action_loss"] == losses["next_action_loss"]


@pytest.mark.parametrize("size", ["embedded", "paper"])
def test_the_real_sizes_compose_and_build(size: str) -> None:
    cfg = compose_experiment("full", size=size)
    module = build_lightning_module(cfg)
    assert module.net.camera.encoder.out_dim == cfg.size.camera_latent
    assert module.net.visual_map.pool.output_size == cfg.size.map_pool


def test_experiments_differ_where_the_paper_rows_differ() -> None:
    names = ("xu2017", "hecker2018", "maps_only", "segmask", "attention")
    parts = {n: build_driving_model(compose_experiment(n, "tiny")).describe() for n in names}
    assert parts["hecker2018"]["render"] == "tomtom"
    assert not parts["maps_only"]["camera"] and parts["maps_only"]["semantic_map"]
    assert parts["segmask"]["segmentation_masks"] and not parts["segmask"]["attention"]
    assert parts["attention"]["attention"]
    xu = build_driving_model(compose_experiment("xu2017", "tiny"))
    assert xu.camera.out_dim == xu.camera.lstm_hidden  # h_t only, no z_I skip


def test_feature_width_comes_from_config_and_is_checked() -> None:
    net = build_driving_model(compose_experiment("attention", "tiny", ["model.net.feature_dim=20"]))
    assert net(tiny_batch(feature_dim=20)).drivelet.shape == (B, 3, 2)
    with pytest.raises(ValueError, match="20"):
        net(tiny_batch(feature_dim=FEATURES))


def test_promotion_vector_has_unit_norm_or_is_scaled_by_one_over_epsilon() -> None:
    alpha = torch.randn(64, 19, generator=torch.Generator().manual_seed(0)) * 5
    torch.testing.assert_close(promotion_vector(alpha).norm(dim=1), torch.ones(64))
    just_above = alpha / alpha.norm(dim=1, keepdim=True) * 1e-18  # norm 10 x epsilon
    torch.testing.assert_close(promotion_vector(just_above).norm(dim=1), torch.ones(64))
    tiny = alpha * 1e-22  # norm ~ 1e-21, below epsilon = 1e-19
    a = promotion_vector(tiny, eps=1e-19)
    torch.testing.assert_close(a, tiny / 1e-19)
    assert (a.norm(dim=1) < 1).all()
    assert torch.equal(promotion_vector(torch.zeros(2, 19)), torch.zeros(2, 19))


def test_map_attention_weighs_each_mask_by_its_class_weight() -> None:
    attention = MapAttention(feature_dim=FEATURES, hidden_dim=64)
    weights = attention(torch.randn(B, FEATURES), torch.randn(B, 64))
    assert weights.shape == (B, 19)
    torch.testing.assert_close(weights.norm(dim=1), torch.ones(B))
    masks = torch.rand(B, 19, 5, 7)
    promoted = attention.promote(weights, masks)
    torch.testing.assert_close(promoted[1, 4], weights[1, 4] * masks[1, 4])


def test_attention_reads_the_previous_lstm_state_step_by_step() -> None:
    camera = FrontCamera(
        encoder=lambda in_channels: ResNet18Encoder(in_channels, latent_dim=16),
        masks=SegmentationMasks(load_segmentation(None)),
        attention=MapAttention(FEATURES, hidden_dim=64),
    ).eval()
    assert camera.encoder.conv1.in_channels == 22
    batch = tiny_batch()
    out = camera({"camera": batch["camera"]}, batch["features"])
    assert out.attention.shape == (B, K, 19)
    # At t=0, h_(t-1) = 0: the weights depend on n_0 only; later steps on h too.
    expected_first = camera.attention(batch["features"][:, 0], torch.zeros(B, 64))
    torch.testing.assert_close(out.attention[:, 0], expected_first)
    changed = batch["camera"].clone()
    changed[:, 0] = 1 - changed[:, 0]  # a different first frame changes h_0 ...
    out_changed = camera({"camera": changed}, batch["features"])
    torch.testing.assert_close(out_changed.attention[:, 0], out.attention[:, 0])
    assert not torch.allclose(out_changed.attention[:, 1], out.attention[:, 1])  # ... so a_1


def test_gan_step_updates_generator_and_discriminator() -> None:
    module = build("humanlike")
    assert not module.automatic_optimization
    before_net, before_d = snapshot(module.net), snapshot(module.discriminator)
    trainer = fit(module, [tiny_batch()], max_steps=1)
    after_net, after_d = module.net.state_dict(), module.discriminator.state_dict()
    assert all(not torch.equal(before_d[k], after_d[k]) for k in before_d)
    control = [k for k in before_net if k.startswith("control.")]
    assert all(not torch.equal(before_net[k], after_net[k]) for k in control)
    for name in ("d_loss", "g_loss", "d_accuracy", "adversarial_loss", "loss"):
        assert f"train/{name}_step" in trainer.callback_metrics
    trainer.validate(module, DataLoader([tiny_batch(1)], batch_size=None), verbose=False)
    assert 0 <= trainer.callback_metrics["val/d_accuracy"] <= 1


FROM_FRAMES = ("model/camera=resnet18_lstm", "model/segmentation=frozen")  # the paper's path


@pytest.mark.parametrize("name", ["segmask", "full"])
def test_frozen_segmentation_does_not_change_in_training(name: str) -> None:
    module = build(name, *FROM_FRAMES)
    segmentation = module.net.camera.masks.network
    before = snapshot(segmentation)  # parameters and batch-norm statistics
    first_conv = module.net.camera.encoder.conv1.weight.detach().clone()
    fit(module, [tiny_batch(0), tiny_batch(1)], max_steps=2)
    after = segmentation.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not segmentation.training and not any(p.requires_grad for p in segmentation.parameters())
    assert not torch.equal(first_conv, module.net.camera.encoder.conv1.weight)  # it did train
    optimised = {
        id(p) for opt in module.trainer.optimizers for g in opt.param_groups for p in g["params"]
    }
    assert not optimised & {id(p) for p in segmentation.parameters()}


def test_imitation_overfits_32_fixed_samples() -> None:
    make_deterministic(0)
    module = build("maps_only", "model.lr=3e-3")  # the cheapest model: no ResNet
    batches = [tiny_batch(seed, batch_size=8) for seed in range(4)]  # 32 samples

    def mean_loss() -> float:
        with torch.no_grad():
            return (
                sum(float(module.net.compute_loss(b, module.net(b))["loss"]) for b in batches) / 4
            )

    initial = mean_loss()
    fit(module, batches, max_epochs=20)
    final = mean_loss()
    assert final < 0.6 * initial, (initial, final)


def test_validation_reports_mse_in_real_units() -> None:
    stats = NormalisationStats(
        steering_mean_deg=2.0, steering_std_deg=50.0, speed_mean_kmh=30.0, speed_std_kmh=10.0
    )
    module = build_lightning_module(compose_experiment("maps_only", "tiny"), stats=stats)
    batch = tiny_batch()
    trainer = Trainer(accelerator="cpu", logger=False, enable_progress_bar=False)
    trainer.validate(module, DataLoader([batch], batch_size=None), verbose=False)
    module.eval()
    with torch.no_grad():
        prediction = module(batch)
    human = batch["target"][:, 0] * torch.tensor([50.0, 10.0]) + torch.tensor([2.0, 30.0])
    steering_mse = ((prediction.steering_deg - human[:, 0]) ** 2).mean()
    speed_mse = ((prediction.speed_kmh - human[:, 1]) ** 2).mean()
    metrics = trainer.callback_metrics
    torch.testing.assert_close(metrics["val/mse_steering_deg2"], steering_mse)
    torch.testing.assert_close(metrics["val/mse_speed_kmh2"], speed_mse)
    assert module.net.stats == stats
    shards_layout = {
        "steering_deg": {"mean": 2.0, "std": 50.0},
        "speed_kmh": {"mean": 30, "std": 10},
    }
    assert NormalisationStats.from_normalisation(shards_layout) == stats


def test_same_seed_same_model_and_gradients_and_attention_learns() -> None:
    def run() -> tuple[torch.Tensor, torch.Tensor]:
        make_deterministic(7)
        net = build_driving_model(compose_experiment("attention", "tiny"))
        loss = net.compute_loss(tiny_batch(), net(tiny_batch()))["loss"]
        loss.backward()
        assert net.camera.attention.mlp[0].weight.grad.abs().sum() > 0  # learns through PCM
        return loss.detach(), net.camera.encoder.spatial[0].weight.grad  # the mask CNN

    (loss_a, grad_a), (loss_b, grad_b) = run(), run()
    assert torch.equal(loss_a, loss_b) and torch.equal(grad_a, grad_b)


def test_imagenet_weights_load_from_a_local_file_into_a_22_channel_resnet(tmp_path: Path) -> None:
    reference = torchvision.models.resnet18(weights=None)
    torch.save(reference.state_dict(), tmp_path / "resnet18.pth")
    encoder = ResNet18Encoder(in_channels=22, latent_dim=16, weights_path=tmp_path / "resnet18.pth")
    torch.testing.assert_close(encoder.conv1.weight[:, :3], reference.conv1.weight)
    assert not encoder.conv1.weight[:, 3:].any()  # masks start with zero filters
    torch.testing.assert_close(
        encoder.layer4[1].bn2.running_var, reference.layer4[1].bn2.running_var
    )

    alexnet = torchvision.models.alexnet(weights=None)
    torch.save(alexnet.state_dict(), tmp_path / "alexnet.pth")
    visual = VisualMapEncoder(latent_dim=8, weights_path=tmp_path / "alexnet.pth")
    torch.testing.assert_close(visual.features[10].weight, alexnet.features[10].weight)
    with pytest.raises(KeyError, match="do not fit"):
        VisualMapEncoder(weights_path=tmp_path / "resnet18.pth")


def test_an_encoder_pretrained_alone_loads_into_a_driving_model(tmp_path: Path) -> None:
    module = EncoderPretrainModule(ResNet18Encoder(latent_dim=16), input_key="camera", lr=1e-3)
    fit(module, [tiny_batch()], max_steps=1)
    torch.save(module.encoder.state_dict(), tmp_path / "camera_encoder.pth")
    reloaded = ResNet18Encoder(latent_dim=16, weights_path=tmp_path / "camera_encoder.pth")
    for key, value in module.encoder.state_dict().items():
        torch.testing.assert_close(reloaded.state_dict()[key], value)


def test_discriminator_gives_one_logit_per_drivelet() -> None:
    discriminator = DriveletDiscriminator()
    logits = discriminator(tiny_batch()["target"])
    assert logits.shape == (B,)
    hidden = [m.out_features for m in discriminator.mlp if isinstance(m, torch.nn.Linear)]
    assert hidden == [10, 10, 10, 1]


def test_learning_rate_warms_up_then_decays_along_a_cosine() -> None:
    schedule = WarmupCosine(warmup_fraction=0.1, min_factor=0.05)
    factors = [schedule.factor(step, 100) for step in range(100)]
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)
    assert all(a <= b for a, b in itertools.pairwise(factors[:10]))  # warm-up rises
    assert all(a >= b for a, b in itertools.pairwise(factors[10:]))  # then only falls
    assert factors[55] == pytest.approx(0.05 + 0.95 * 0.5, abs=0.02)  # half-way: the middle
    assert schedule.factor(99, 100) == pytest.approx(0.05, abs=1e-3)


@pytest.mark.parametrize("name", ["maps_only", "humanlike"])
def test_training_follows_the_schedule(name: str) -> None:
    rates = ["model.lr=1e-3"] + (["model.discriminator_lr=1e-3"] if name == "humanlike" else [])
    module = build(name, *rates, "model.warmup_fraction=0.25", "model.min_lr_factor=0.1")
    trainer = fit(module, [tiny_batch(seed) for seed in range(4)], max_epochs=2)
    rates = [opt.param_groups[0]["lr"] for opt in trainer.optimizers]
    # 8 steps: 2 warm-up, 6 on the cosine; after the last one the rate is near the floor
    assert all(rate == pytest.approx(1e-3 * WarmupCosine(0.25, 0.1).factor(8, 8)) for rate in rates)
    assert all(rate < 2e-4 for rate in rates)


def _train_config(*overrides: str):
    from semdrive.config import load_config

    return load_config("train", ["+experiment=maps_only", *overrides], resolve=False)


def test_callbacks_are_a_config_group() -> None:
    """conf/callbacks/: the default builds the best/last checkpoint and the loss history;
    `callbacks=none` builds nothing; `callbacks=early_stopping` adds an early stop."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    from semdrive.experiment import BEST_CHECKPOINT
    from semdrive.training.run import EpochHistory, training_callbacks

    default = training_callbacks(_train_config("checkpoint_dir=/tmp/x"))
    (best,) = [c for c in default if isinstance(c, ModelCheckpoint)]
    assert best.monitor == "val/loss" and best.save_last and best.dirpath == "/tmp/x"
    assert f"{best.filename}.ckpt" == BEST_CHECKPOINT  # what evaluation and driving load
    assert any(isinstance(c, EpochHistory) for c in default)
    assert not any(isinstance(c, EarlyStopping) for c in default)  # the training rule
    assert training_callbacks(_train_config("callbacks=none")) == []
    stops = [c for c in training_callbacks(_train_config("callbacks=early_stopping"))
             if isinstance(c, EarlyStopping)]  # fmt: skip
    assert len(stops) == 1 and stops[0].monitor == "val/loss" and stops[0].patience == 2
    less = training_callbacks(_train_config("callbacks.learning_rate_monitor=null"))
    assert len(less) == len(default) - 1


def test_data_and_logger_are_config_groups(tmp_path: Path) -> None:
    """conf/data/ instantiates the shards' DataModule with the size's batch; conf/logger/
    the MLflow logger; conf/paths/ moves every stage's files at once."""
    from hydra.utils import instantiate

    from semdrive.config import load_config

    cfg = _train_config("data.batch_size=64", f"paths.data_dir={tmp_path}")
    assert cfg.data._target_.endswith("ShardDataModule") and cfg.data.batch_size == 64
    assert cfg.data.shards_dir == f"{tmp_path}/shards"
    assert cfg.logger._target_.endswith("MLFlowLogger")
    assert _train_config().data.batch_size == _train_config().size.batch_size
    logger = instantiate(_train_config(f"logger.tracking_uri=sqlite:///{tmp_path}/m.db").logger)
    assert logger._experiment_name == "semdrive" and logger._run_name == "maps_only"
    for stage in ("matching", "features", "shards", "clusters", "baseline", "drive"):
        stage_cfg = load_config(stage, [f"paths.data_dir={tmp_path}"], resolve=False)
        assert stage_cfg.paths.data_dir == str(tmp_path)


def test_every_network_trains_under_the_same_rule() -> None:
    """The same cap, batches and stopping rule whatever the experiment (a fair Table II)."""
    from semdrive.experiment import available_experiments

    rules = set()
    for name in available_experiments():  # an experiment's file could override the size
        size = compose_experiment(name, size="embedded").size
        rule = (size.epochs, size.train_batches_per_epoch, "early_stopping_patience" in size)
        rules.add((*rule, "epochs_by_experiment" in size))
    assert len(rules) == 1  # one cap and one batch count for all
    (epochs, batches, patience, per_experiment_caps) = rules.pop()
    assert epochs >= 1 and batches >= 1
    assert not patience and not per_experiment_caps  # no early stop, no per-model caps


def test_the_learning_rate_sweep_gives_every_rate_its_own_run() -> None:
    from hydra import compose, initialize_config_dir

    from semdrive.config import conf_dir

    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(
            "train", ["+experiment=maps_only", "+hparams_search=lr"], return_hydra_config=True
        )
        rates = str(cfg.hydra.sweeper.params["model.lr"]).split(",")
        job = compose("train", ["+experiment=maps_only", "+hparams_search=lr", "model.lr=3e-4"])
    assert [float(r) for r in rates] == [1e-4, 3e-4, 1e-3, 3e-3]
    assert job.checkpoint_dir == "checkpoints/lr_sweep/maps_only/lr0.0003"
    assert job.logger.tags.sweep == "lr" and job.model.lr == pytest.approx(3e-4)


@pytest.mark.parametrize("name", ["camera", "segmask", "attention"])
def test_cached_camera_models_read_the_cache_and_train_their_encoder(name: str) -> None:
    module = build(name)
    camera = module.net.camera
    assert camera.source == "cache"
    expected = {"camera_features", "flow"} | ({"masks"} if name != "camera" else set())
    assert expected <= set(module.net.inputs) and "camera" not in module.net.inputs
    batch = tiny_batch()
    del batch["camera"]  # a cached model never touches the pixels
    before = snapshot(camera.encoder)
    fit(module, [batch], max_steps=2)
    after = camera.encoder.state_dict()
    assert all(not torch.equal(before[k], after[k]) for k in before if k.endswith("weight"))


def test_cached_encoder_sees_motion_and_masks() -> None:
    from semdrive.models.backbones import CachedFrameEncoder

    encoder = CachedFrameEncoder(mask_classes=19, latent_dim=8, feature_channels=6)
    features, flow = torch.rand(3, 6, 2, 4), torch.randn(3, 2, 18, 32)
    masks = torch.rand(3, 19, 18, 32)
    z = encoder(features, flow, masks)
    assert z.shape == (3, 8)
    assert not torch.allclose(encoder(features, flow * 3, masks), z)  # flow matters
    assert not torch.allclose(encoder(features, flow, masks * 0), z)  # masks matter
    with pytest.raises(ValueError, match="mask channels"):
        encoder(features, flow)


def test_the_paper_path_reads_the_pixels() -> None:
    module = build("attention", *FROM_FRAMES)
    assert module.net.camera.source == "frames"
    assert "camera" in module.net.inputs and "masks" not in module.net.inputs


def test_a_checkpoint_loads_its_model_without_the_training_data(tmp_path: Path) -> None:
    """The checkpoint carries its resolved model config and data contract: driving loads it
    with no config and no shards, and the loaded model predicts what the trained one did."""
    from semdrive.contracts import MODEL_RECORD_KEY
    from semdrive.experiment import load_trained_module

    cfg = compose_experiment("maps_only", size="tiny")
    module = build_lightning_module(cfg)
    module.model_record = {
        "experiment": "maps_only",
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "data": {"history": K, "stride": 2},
    }
    trainer = fit(module, [tiny_batch(seed) for seed in range(2)], max_epochs=1)
    trainer.save_checkpoint(tmp_path / "best.ckpt")
    assert MODEL_RECORD_KEY in torch.load(tmp_path / "best.ckpt", weights_only=False)
    loaded, contract = load_trained_module(tmp_path / "best.ckpt")
    assert contract == {"history": K, "stride": 2}
    batch = tiny_batch(7)
    module.eval()
    with torch.no_grad():
        assert torch.equal(loaded(batch).drivelet_real, module(batch).drivelet_real)
    torch.save({"state_dict": module.state_dict()}, tmp_path / "plain.ckpt")
    with pytest.raises(ValueError, match="not a semdrive training"):
        load_trained_module(tmp_path / "plain.ckpt")

"""What goes on which entity path: the ``Drawer`` turns the loop's packets into Rerun archetypes on
one ``RecordingStream``. Only the recorder's worker thread calls it (it keeps the camera, the field
map, the link's last state and the map's targets between frames)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt

from edge.recording.entities import (
    PATH_CAMERA_3D,
    PATH_CENTRES,
    PATH_DETECTIONS,
    PATH_DROPS,
    PATH_FIELD,
    PATH_FIELD_CART,
    PATH_FIELD_PLANTS,
    PATH_FIELD_SPRAYS,
    PATH_FIELD_TARGETS,
    PATH_FOOTPRINT,
    PATH_FPS,
    PATH_IMAGE,
    PATH_LATENCY,
    PATH_LINK,
    PATH_LOG,
    PATH_MASKS,
    PATH_PEAKS,
    PATH_RECORDER,
    PATH_SKELETONS,
    PATH_TARGETS,
    PATH_WORLD,
    TIMELINE_CAPTURE,
    TIMELINE_FRAME,
)
from edge.recording.overlays import (
    NUTSEDGE_RGB,
    PEAK_RGB,
    FloatArray,
    MapTargets,
    encode_jpeg,
    mask_outlines_px,
    owner_colours,
    plant_colours,
    scale_uv_px,
    skeleton_strips_px,
)
from edge.recording.packets import (
    Detections,
    FieldMapPacket,
    FramePacket,
    LoopStatus,
    RecordedCamera,
    SpraysPacket,
    TargetMarks,
    TextPacket,
)

if TYPE_CHECKING:
    import rerun as rr


class Drawer:
    """image_scale, image_every_n, jpeg_quality, class_names: as ``Recorder`` takes them.
    counts: () -> (frames dropped, errors) so far, drawn under ``metrics/recorder/`` each frame."""

    def __init__(
        self,
        *,
        image_scale: float,
        image_every_n: int,
        jpeg_quality: int | None,
        class_names: Sequence[str],
        camera: RecordedCamera | None,
        counts: Callable[[], tuple[int, int]],
    ) -> None:
        self.image_scale = image_scale
        self.image_every_n = image_every_n
        self.jpeg_quality = jpeg_quality
        self.class_names = tuple(class_names)
        self.camera = camera
        self.counts = counts
        self.field_map: FieldMapPacket | None = None
        self.link_state: str | None = None
        self.map_targets = MapTargets()

    def log_static(self, rec: rr.RecordingStream) -> None:
        """What every new file or viewer gets first: coordinates, classes, the link's state, the
        field map and the camera (its pose, pinhole and footprint), all static."""
        import rerun as rr

        rec.log("/", rr.ViewCoordinates.FRD, static=True)
        rec.log(
            "/",
            rr.AnnotationContext(
                [
                    rr.AnnotationInfo(id=i, label=name, color=NUTSEDGE_RGB if name == "nutsedge" else None)
                    for i, name in enumerate(self.class_names)
                ]
            ),
            static=True,
        )
        rec.log(PATH_WORLD, rr.ViewCoordinates.FRD, static=True)
        rec.log(PATH_FIELD, rr.ViewCoordinates.FRD, static=True)
        if self.link_state is not None:
            rec.log(PATH_LINK, rr.TextLog(f"link {self.link_state}", level="INFO"))
        if self.field_map is not None:
            self.log_field_map(rec, self.field_map)
        cam = self.camera
        if cam is None:
            return
        k, resolution_wh = self.logged_pinhole(cam)
        rot = np.asarray(cam.rotation_cart_from_cam, np.float64)
        pos = np.asarray(cam.camera_position_cart_m, np.float64).reshape(3)
        height_m = float(cam.ground_z_cart_m - pos[2])
        rec.log(PATH_CAMERA_3D, rr.Transform3D(translation=pos, mat3x3=rot), static=True)
        rec.log(
            PATH_CAMERA_3D,
            rr.Pinhole(
                image_from_camera=k,
                resolution=list(resolution_wh),
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=height_m if height_m > 0 else None,
            ),
            static=True,
        )
        if cam.footprint_cart_m is not None and len(cam.footprint_cart_m) >= 3:
            xy = np.asarray(cam.footprint_cart_m, np.float64).reshape(-1, 2)
            ring = np.column_stack([xy, np.full(len(xy), cam.ground_z_cart_m)])
            strip = rr.LineStrips3D([np.vstack([ring, ring[:1]])])
            rec.log(PATH_FOOTPRINT, strip, static=True)
            rec.log(f"{PATH_FIELD_CART}/footprint", strip, static=True)

    def logged_pinhole(self, cam: RecordedCamera) -> tuple[FloatArray, tuple[int, int]]:
        """K [3, 3] and resolution (w, h) of the image as logged (frame × ``image_scale``, the
        size ``cv2.resize`` gives it), so the pinhole and camera/image agree."""
        s = self.image_scale
        w, h = cam.image_size_wh
        size = (max(1, round(w * s)), max(1, round(h * s)))
        k = np.asarray(cam.camera_matrix_px, np.float64).copy()
        k[0, :] *= size[0] / w
        k[1, :] *= size[1] / h
        return k, size

    def ground_z_m(self) -> float:
        return self.camera.ground_z_cart_m if self.camera is not None else 0.0

    def log_field_map(self, rec: rr.RecordingStream, fm: FieldMapPacket) -> None:
        import rerun as rr

        z = self.ground_z_m()
        (x0, x1), (y0, y1) = fm.x_range_m, fm.y_range_m
        outline = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z], [x0, y0, z]])
        rec.log(f"{PATH_FIELD}/strip", rr.LineStrips3D([outline], colors=[[120, 120, 120]]), static=True)
        xyz = np.column_stack([fm.plants_xy_m, np.full(len(fm.plants_xy_m), z)])
        rec.log(
            PATH_FIELD_PLANTS,
            rr.Points3D(xyz, radii=0.01, colors=[[255, 255, 255]], labels=None),
            static=True,
        )

    def log_sprays(self, rec: rr.RecordingStream, sp: SpraysPacket) -> None:
        import rerun as rr

        r = sp.rects_m
        z = self.ground_z_m()
        centres = np.column_stack([(r[:, 0] + r[:, 1]) / 2, (r[:, 2] + r[:, 3]) / 2, np.full(len(r), z)])
        half = np.column_stack([(r[:, 1] - r[:, 0]) / 2, (r[:, 3] - r[:, 2]) / 2, np.full(len(r), 0.001)])
        rec.log(
            PATH_FIELD_SPRAYS,
            rr.Boxes3D(centers=centres, half_sizes=half, colors=[[0, 150, 255]], fill_mode="solid"),
        )

    def log_text(self, rec: rr.RecordingStream, t: TextPacket) -> None:
        import rerun as rr

        rec.set_time(TIMELINE_CAPTURE, timestamp=np.datetime64(t.wall_ns, "ns"))
        rec.log(PATH_LOG, rr.TextLog(t.message, level=t.level))

    def log_frame(self, rec: rr.RecordingStream, f: FramePacket) -> None:
        import rerun as rr

        rec.set_time(TIMELINE_FRAME, sequence=f.frame_index)
        rec.set_time(TIMELINE_CAPTURE, timestamp=np.datetime64(f.capture_wall_ns, "ns"))
        if f.image_rgb is not None and f.frame_index % self.image_every_n == 0:
            self.log_image(rec, f.image_rgb)
        if f.detections is not None:
            self.log_detections(rec, f.detections)
        if f.cart_odom_m is not None:
            rec.log(PATH_FIELD_CART, rr.Transform3D(translation=[float(f.cart_odom_m), 0.0, 0.0]))
        if f.targets is not None:
            self.log_targets(rec, f.targets, f.cart_odom_m)
        st = f.status if f.status is not None else LoopStatus()
        for stage, ms in (st.latency_ms or {}).items():
            rec.log(f"{PATH_LATENCY}/{stage}", rr.Scalars(float(ms)))
        if st.fps is not None:
            rec.log(PATH_FPS, rr.Scalars(float(st.fps)))
        for reason, count in (st.drops or {}).items():
            rec.log(f"{PATH_DROPS}/{reason}", rr.Scalars(float(count)))
        dropped, errors = self.counts()
        rec.log(f"{PATH_RECORDER}/frames_dropped", rr.Scalars(float(dropped)))
        rec.log(f"{PATH_RECORDER}/errors", rr.Scalars(float(errors)))
        if st.link_state is not None and st.link_state != self.link_state:
            self.link_state = st.link_state
            level = "INFO" if st.link_state in ("up", "healthy", "ok") else "WARN"
            rec.log(PATH_LINK, rr.TextLog(f"link {st.link_state}", level=level))

    def log_image(self, rec: rr.RecordingStream, image_rgb: npt.NDArray[np.uint8]) -> None:
        """camera/image: the frame × ``image_scale``, JPEG (``jpeg_quality``) or raw."""
        import rerun as rr

        s = self.image_scale
        img: npt.NDArray[Any] = np.asarray(image_rgb)
        if s != 1.0:
            h, w = img.shape[:2]
            size = (max(1, round(w * s)), max(1, round(h * s)))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        if self.jpeg_quality is None:
            rec.log(PATH_IMAGE, rr.Image(img, color_model="L" if img.ndim == 2 else "RGB"))
        else:
            rec.log(
                PATH_IMAGE,
                rr.EncodedImage(contents=encode_jpeg(img, self.jpeg_quality), media_type="image/jpeg"),
            )

    def log_detections(self, rec: rr.RecordingStream, d: Detections) -> None:
        """camera/detections, masks, skeletons, centres: frame px × ``image_scale``, each plant in
        the colour of its track id."""
        import rerun as rr

        s = self.image_scale
        tracks = None if d.track_ids is None else np.asarray(d.track_ids, np.int64).reshape(-1)
        if d.boxes_xyxy_px is not None:
            boxes = np.asarray(d.boxes_xyxy_px, np.float64).reshape(-1, 4) * s
            n = len(boxes)
            scores = np.asarray(d.scores if d.scores is not None else np.full(n, math.nan), np.float64)
            cls = np.asarray(d.class_ids if d.class_ids is not None else np.zeros(n), np.int64).reshape(-1)
            labels = [
                f"{self.class_names[c] if 0 <= c < len(self.class_names) else c} {sc:.2f}"
                for c, sc in zip(cls.tolist(), scores.reshape(-1).tolist(), strict=True)
            ]
            if tracks is not None and len(tracks) == n:
                labels = [
                    f"{lab.rsplit(' ', 1)[0]} #{t} {lab.rsplit(' ', 1)[1]}" if t >= 0 else lab
                    for lab, t in zip(labels, tracks.tolist(), strict=True)
                ]
            rec.log(
                PATH_DETECTIONS,
                rr.Boxes2D(
                    array=boxes,
                    array_format=rr.Box2DFormat.XYXY,
                    labels=labels,
                    class_ids=cls,
                    colors=owner_colours(np.arange(n), tracks),
                ),
            )
        if d.masks is not None:
            outlines, owner = mask_outlines_px(d.masks, s)
            rec.log(PATH_MASKS, rr.LineStrips2D(outlines, colors=owner_colours(owner, tracks), radii=0.6))
        if d.skeletons_px is not None:
            skeletons = d.skeletons_px() if callable(d.skeletons_px) else d.skeletons_px
            strips, plant = skeleton_strips_px(skeletons, s)
            rec.log(PATH_SKELETONS, rr.LineStrips2D(strips, colors=owner_colours(plant, tracks), radii=1.0))
        if d.centres_px is not None:
            uv = scale_uv_px(d.centres_px, s)
            colours = owner_colours(np.arange(len(uv)), tracks)
            rec.log(PATH_CENTRES, rr.Points2D(uv, radii=3.0, colors=colours))
        if d.peaks_px is not None:
            rec.log(PATH_PEAKS, rr.Points2D(scale_uv_px(d.peaks_px, s), radii=1.5, colors=PEAK_RGB))

    def log_targets(self, rec: rr.RecordingStream, t: TargetMarks, cart_odom_m: float | None) -> None:
        """world/targets on the ground plane, and (with the odometry and the ids) the map's targets."""
        import rerun as rr

        xy = np.asarray(t.targets_cart_m, np.float64).reshape(-1, 2)
        m = len(xy)
        ground_z = self.ground_z_m()
        xyz = np.column_stack([xy, np.full(m, ground_z)])
        radii = np.broadcast_to(
            np.asarray(t.target_radius_m if t.target_radius_m is not None else 0.02, np.float64), (m,)
        )
        ids = [] if t.target_ids is None else [int(i) for i in np.asarray(t.target_ids).reshape(-1)]
        have_ids = len(ids) == m
        labels = [f"#{i}" for i in ids] if have_ids else None
        colours = plant_colours(ids) if have_ids else plant_colours(np.arange(m))
        rec.log(PATH_TARGETS, rr.Points3D(xyz, radii=radii, labels=labels, colors=colours))
        if cart_odom_m is None or not have_ids:
            return
        # On the map: the newest MAP_TARGETS targets sent stay drawn where each was sent, on one
        # entity (an entity per target grew the SDK for every target of the shift).
        for k, tid in enumerate(ids):
            self.map_targets.add(tid, (xyz[k, 0] + float(cart_odom_m), xyz[k, 1], ground_z), radii[k])
        held = self.map_targets.ids()
        rec.log(
            PATH_FIELD_TARGETS,
            rr.Points3D(
                self.map_targets.xyz_m(),
                radii=self.map_targets.radii_m(),
                labels=[f"#{i}" for i in held],
                colors=plant_colours(held),
            ),
        )

# Real-photo worlds, 4-camera rig (Ford-CVL layout): same places, roads and held-out Gorinchem as
# sim_photo, other drives and occluders (seed 21).
# pureacl sim --config sim_photo_surround --out data/photo_surround
seed: 21
rig: surround
size: null            # 192x128 per camera
splits:
  train_towns: 4
  test_towns: 1
  drives_per_town: 4
  test_drives_per_town: 4
  frames_per_drive: 30    # 4 places x 4 drives x 30 = 480 training frames; Gorinchem 4 x 30 = 120 (test2)
  val_frames: 30
  same_area_frames: 30
satellite:
  misregistration_m: 0.5
  tile_size: 640          # 512 px at mercator_mpp(lat, 18, 2) is only 94.5 m at Gorinchem's 51.8 deg N (< 96.1 m)
drive:
  speed_min: 3.0
  speed_max: 9.0
  moving_cars: 6
  pedestrians: 12
write:
  masks: true
photo:
  # Paris, Manila and west Las Vegas are too small or have no road where the 96-m patch fits: not used
  places: [deeposlandia-inria-austin, fair-utilities-kampala-oam, apls-spacenet-vegas, weitsicht-vienna,
           deepforest-pdok-gorinchem]
  test_places: [deepforest-pdok-gorinchem]

<?xml version="1.0"?>
<opencv_storage>
<obj_count>1</obj_count>
<objects>
  tub</objects>
<model_count>
  2</model_count>
<tub>
  <shape>cylinder</shape>
  <size_m>
    0.095 0.095 0.085</size_m>
  <distance_m>1.</distance_m>
  <textureless>1</textureless>
  <color_bgr>
    236 240 240</color_bgr>
  <views>
    <_>
      <angle_deg>0.</angle_deg>
      <image>models/tub/view_000.png</image>
      <mask>models/tub/mask_000.png</mask></_>
    <_>
      <angle_deg>180.</angle_deg>
      <image>models/tub/view_180.png</image>
      <mask>models/tub/mask_180.png</mask></_></views></tub>
</opencv_storage>

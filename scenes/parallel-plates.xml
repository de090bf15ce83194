<?xml version="1.0" encoding="utf-8"?>
<!-- Two parallel, directly opposed unit squares one unit apart, facing each
     other, as shapes::parallel_squares(1, 1) makes them: "bottom" in z = 0
     facing +z emits 1 and reflects 0.5; "top" in z = 1 facing -z reflects 0.5.
     The form factor between them is F = 0.19982 (form-factors.md), so
     B_bottom = E / (1 - (rho F)^2) = 1.01008 and B_top = rho F B_bottom =
     0.10092; everything else escapes into the empty surroundings. -->
<scene>
  <head>
    <camera eye=".5,-1.5,.5" target=".5,.5,.5" up="0,0,1" fov="60"/>
    <objectdef name="bottom">
      <triangleset name="bottom" emission="1,1,1" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="1" y="0" z="0"/>
          <vertex x="1" y="1" z="0"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="1" y="1" z="0"/>
          <vertex x="0" y="1" z="0"/>
        </triangle>
      </triangleset>
    </objectdef>
    <objectdef name="top">
      <triangleset name="top" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="0" y="0" z="1"/>
          <vertex x="0" y="1" z="1"/>
          <vertex x="1" y="1" z="1"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="1"/>
          <vertex x="1" y="1" z="1"/>
          <vertex x="1" y="0" z="1"/>
        </triangle>
      </triangleset>
    </objectdef>
  </head>
  <body>
    <object name="bottom"/>
    <object name="top"/>
  </body>
</scene>

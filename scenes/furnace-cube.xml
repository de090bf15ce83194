<?xml version="1.0" encoding="utf-8"?>
<!-- A furnace: the closed cube [0,1]^3 seen from inside, six faces named by
     the axis and the coordinate they lie on (x0 is the face x = 0), each the
     triangles (a,b,c), (a,c,d) of its corners, exactly as
     shapes::unit_cube_inward makes them, every face facing into the cube and
     every edge shared by two faces with the same corner coordinates. Uniform
     material: emission 1 and reflectivity 0.5 everywhere, so the exact
     solution is B = E / (1 - rho) = 2 on every patch. -->
<scene>
  <head>
    <camera eye=".5,.5,.95" target=".5,.5,0" up="0,1,0" fov="90"/>
    <objectdef name="cube">
      <triangleset name="x0" emission="1,1,1" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="0" y="1" z="0"/>
          <vertex x="0" y="1" z="1"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="0" y="1" z="1"/>
          <vertex x="0" y="0" z="1"/>
        </triangle>
      </triangleset>
      <triangleset name="x1" emission="1,1,1" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="1" y="0" z="0"/>
          <vertex x="1" y="0" z="1"/>
          <vertex x="1" y="1" z="1"/>
        </triangle>
        <triangle>
          <vertex x="1" y="0" z="0"/>
          <vertex x="1" y="1" z="1"/>
          <vertex x="1" y="1" z="0"/>
        </triangle>
      </triangleset>
      <triangleset name="y0" emission="1,1,1" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="0" y="0" z="1"/>
          <vertex x="1" y="0" z="1"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="1" y="0" z="1"/>
          <vertex x="1" y="0" z="0"/>
        </triangle>
      </triangleset>
      <triangleset name="y1" emission="1,1,1" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x="0" y="1" z="0"/>
          <vertex x="1" y="1" z="0"/>
          <vertex x="1" y="1" z="1"/>
        </triangle>
        <triangle>
          <vertex x="0" y="1" z="0"/>
          <vertex x="1" y="1" z="1"/>
          <vertex x="0" y="1" z="1"/>
        </triangle>
      </triangleset>
      <triangleset name="z0" emission="1,1,1" reflectivity=".5,.5,.5">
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
      <triangleset name="z1" emission="1,1,1" reflectivity=".5,.5,.5">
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
    <object name="cube"/>
  </body>
</scene>

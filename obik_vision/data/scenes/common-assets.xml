<!-- Shared look of the obik-vision mechanisms: textured materials, lights, the table.
     Included by every scene in this folder. Textures come from tools/make_textures.py. -->
<mujocoinclude>
  <asset>
    <texture name="tex_table" type="2d" file="textures/table.png"/>
    <texture name="tex_base" type="2d" file="textures/base.png"/>
    <texture name="tex_red" type="2d" file="textures/link_red.png"/>
    <texture name="tex_green" type="2d" file="textures/link_green.png"/>
    <texture name="tex_blue" type="2d" file="textures/link_blue.png"/>
    <texture name="tex_yellow" type="2d" file="textures/link_yellow.png"/>
    <texture name="tex_purple" type="2d" file="textures/link_purple.png"/>
    <texture name="tex_cyan" type="2d" file="textures/link_cyan.png"/>
    <material name="table" texture="tex_table" texrepeat="2 2" texuniform="true"/>
    <material name="base" texture="tex_base" texrepeat="2 2" texuniform="true"/>
    <material name="red" texture="tex_red" texrepeat="2 2" texuniform="true"/>
    <material name="green" texture="tex_green" texrepeat="2 2" texuniform="true"/>
    <material name="blue" texture="tex_blue" texrepeat="2 2" texuniform="true"/>
    <material name="yellow" texture="tex_yellow" texrepeat="2 2" texuniform="true"/>
    <material name="purple" texture="tex_purple" texrepeat="2 2" texuniform="true"/>
    <material name="cyan" texture="tex_cyan" texrepeat="2 2" texuniform="true"/>
  </asset>
</mujocoinclude>
